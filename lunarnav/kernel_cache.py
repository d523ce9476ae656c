"""numba's on-disk cache of the project's kernels, one key per kernel module; and the clock
of compilation.

numba finds where a ``cache=True`` function is cached through its cache locators;
:func:`lunarnav.provenance.configure_numba_cache` puts :class:`ProjectCacheLocator` first
(``NUMBA_CACHE_LOCATOR_CLASSES``, inherited by worker processes), so numba imports this
module when it meets the first kernel. For a function defined in a module of the project
the locator answers the folder ``<root>/<module>/<key[:16]>`` and the freshness stamp
``key``, where ``key`` is :func:`lunarnav.provenance.module_key` of the module: the hash of
every project source the module can reach through its imports. So an edit recompiles the
kernels of the modules that can reach the edited file and no others, and going back to
earlier sources finds their folder again. Functions outside the project fall through to
numba's own locators.

Each module's folder keeps the :data:`~lunarnav.provenance.KEEP_IDENTITIES` most recently
used keys (:func:`lunarnav.provenance.prune_cache`).

:func:`compile_seconds` is the wall time this process has spent compiling (numba's
``numba:compile`` events, which fire only when a kernel is not in the cache; nested and
concurrent compilations counted once), so a command reports its compile time beside its
run time; :func:`lunarnav.provenance.announce_compiles` asks for one line on stderr
before the first compilation of the process.
"""

import os
import sys
import tempfile
import threading
import time

from numba.core import caching, event

from lunarnav import provenance

_PREPARED = {}
_PREPARE_LOCK = threading.Lock()


def kernel_dir(module):
    """The folder of the compiled kernels of project module ``module`` for its current
    sources."""
    key = provenance.module_key(module)
    return os.path.join(provenance.kernel_cache_root(), module, key[:provenance.DIR_HASH_CHARS])


def _prepare(module):
    """The module's folder, created, marked used and its old keys pruned (once per process)."""
    with _PREPARE_LOCK:
        path = _PREPARED.get(module)
        if path is None:
            path = kernel_dir(module)
            try:
                provenance.mark_used(path)
                tempfile.TemporaryFile(dir=path).close()
            except OSError:  # cannot write: compile for this process only (nothing pruned)
                path = tempfile.mkdtemp(prefix=f"lunarnav-numba-{module}-")
            else:
                provenance.prune_cache(os.path.dirname(path), os.path.basename(path))
                if not _PREPARED:  # folders of the earlier layout, by the same rule
                    provenance.prune_cache(provenance.kernel_cache_root(), None,
                                           only=provenance.OLD_LAYOUT)
            _PREPARED[module] = path
        return path


class ProjectCacheLocator(caching._CacheLocator):
    """Cache locator of the project's compiled functions (see the module docstring)."""

    def __init__(self, py_func, module, py_file):
        self._py_file = py_file  # numba names it when a function cannot be cached
        self._lineno = py_func.__code__.co_firstlineno
        self._stamp = provenance.module_key(module)
        self._path = _prepare(module)

    def get_cache_path(self):
        return self._path

    def get_source_stamp(self):
        return self._stamp

    def get_disambiguator(self):
        return str(self._lineno)

    @classmethod
    def from_function(cls, py_func, py_file):
        module = provenance.module_of_file(py_file)
        if module is None:
            return None
        return cls(py_func, module, py_file)


class _CompileClock(event.Listener):
    """Wall time with at least one compilation under way, the compile time of each
    dispatcher net of the compilations it triggered, and the first-compile notice."""

    def __init__(self):
        self._lock = threading.Lock()
        self._local = threading.local()
        self._active = 0
        self._since = 0.0
        self.total = 0.0
        self.count = 0
        self.by_function = {}

    def on_start(self, ev):
        announce()
        now = time.perf_counter()
        with self._lock:
            if self._active == 0:
                self._since = now
            self._active += 1
            self.count += 1
        stack = getattr(self._local, "stack", None)
        if stack is None:
            stack = self._local.stack = []
        stack.append([now, time.thread_time(), 0.0, 0.0])

    def on_end(self, ev):
        now, cpu = time.perf_counter(), time.thread_time()
        start, cpu_start, inner, inner_cpu = self._local.stack.pop()
        if self._local.stack:
            self._local.stack[-1][2] += now - start
            self._local.stack[-1][3] += cpu - cpu_start
        func = ev.data["dispatcher"].py_func
        name = f"{func.__module__}.{func.__qualname__}"
        with self._lock:
            self._active -= 1
            if self._active == 0:
                self.total += now - self._since
            wall, cpu_s, n = self.by_function.get(name, (0.0, 0.0, 0))
            self.by_function[name] = (wall + now - start - inner,
                                      cpu_s + cpu - cpu_start - inner_cpu, n + 1)

    def seconds(self):
        with self._lock:
            extra = time.perf_counter() - self._since if self._active else 0.0
            return self.total + extra


#: Cold compile time (s) of each module's kernels, net of the kernels of other modules
#: they compile: the compiling thread's CPU time measured on the 2-core reference machine
#: (``python benchmarks/bench_coldstart.py --profile``, a machine shared with other jobs:
#: on an idle one this is also about the wall time); the figures the notice sums.
COMPILE_S = {
    "lunarnav.covariance": 24.0, "lunarnav.discretize": 17.0, "lincov.model": 30.6,
    "flight_sw.ekf": 30.4, "truth_sim.kernel": 30.3, "lunarnav.models.measurements": 29.1,
    "trajectory.design": 11.4, "flight_sw.navigation": 11.1, "lincov.loop": 11.0,
    "lunarnav.rotations": 6.4, "lunarnav.linalg": 6.0, "lunarnav.frames": 4.8,
    "truth_sim.imu": 4.1, "flight_sw.control": 4.0, "truth_sim.actuators": 3.9,
    "truth_sim.dynamics": 3.3, "lunarnav.models.gravity": 1.2,
    "lunarnav.models.integrators": 1.1, "flight_sw.starcam": 1.0, "trajectory.nominal": 0.6,
    "lunarnav.models.markov": 0.5,
}


def compile_estimate_s():
    """About how long compiling will take: the :data:`COMPILE_S` of the imported kernel
    modules that have nothing compiled for their current sources."""
    return sum(sec for mod, sec in COMPILE_S.items() if mod in sys.modules and is_cold(mod))


_NOTICE_LOCK = threading.Lock()
_NOTICE_DONE = []


def announce():
    stream = provenance.notice_stream()
    if stream is None:
        return
    with _NOTICE_LOCK:
        if _NOTICE_DONE:
            return
        _NOTICE_DONE.append(True)
    est = compile_estimate_s()
    about = f", about {est:.0f} s" if est >= 1.0 else ""
    try:
        print("compiling the numba kernels for this code version: first run after install "
              f"or an edit{about}", file=stream, flush=True)
    except (OSError, ValueError):
        pass


_CLOCK = _CompileClock()
event.register("numba:compile", _CLOCK)


def compile_seconds():
    """Wall time (s) this process has spent compiling kernels so far."""
    return _CLOCK.seconds()


def compile_profile():
    """``{module.function: (wall s, CPU s, signatures)}``: this process's compile time of
    each function, net of the compilations of its callees that it triggered, summed over
    the signatures it was compiled for (the CPU time is the compiling thread's: other jobs
    on the machine do not lengthen it)."""
    with _CLOCK._lock:
        return dict(_CLOCK.by_function)


def is_cold(module):
    """Whether module ``module`` has no compiled kernel in its folder for its current
    sources (nothing of it was ever compiled from these sources here)."""
    try:
        names = os.listdir(kernel_dir(module))
    except OSError:
        return True
    return not any(n.endswith(".nbi") for n in names)


def compile_count():
    """How many compilations (each function and signature, nested ones included) this
    process has run."""
    return _CLOCK.count
