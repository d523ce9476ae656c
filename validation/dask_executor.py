"""Run Monte Carlo campaigns on a Dask distributed cluster.

:class:`DaskExecutor` implements :class:`validation.executors.Executor` on
``dask.distributed`` (the optional extra ``pip install 'lunarnav[distributed]'``): it
connects to a running scheduler (``tcp://HOST:8786``, or a scheduler file) or starts a
``LocalCluster`` of single-threaded worker processes, and yields ``(index, result)`` as
runs finish, like the local process pool. The semantics are those of the local
executors:

* **Determinism.** A run is a pure function of (scenario, index, root seed); where it
  executes does not change it. Each task carries the hash of the project's source files
  and refuses to run on a worker whose sources differ.
* **Bounded memory.** At most ``in_flight`` runs (default twice the cluster's threads,
  re-read as workers come and go) are submitted at a time; finished futures are
  released at once.
* **Lost workers.** Dask reschedules the runs of a worker that dies (up to the
  scheduler's ``distributed.scheduler.allowed-failures`` deaths per run, default 3);
  each run is yielded exactly once. A run that Dask gives up on (it killed that many
  workers) does not stop the others: they finish, then :class:`WorkersLostError` names
  it (the finished runs are on disk; the same campaign command resumes).
* **Errors are not retried.** Tasks are submitted with ``retries=0``: an exception raised
  by ``fn`` is re-raised by :meth:`DaskExecutor.map_runs` and ends the campaign, as with
  the local pool (a campaign's task returns a failure record for a failed run; it raises
  only for a broken setup).
* **Where results go.** With a shared file system (``shared_fs=True``, the default for
  a local cluster) the workers write the run files into the campaign directory
  themselves. Otherwise (the default with a scheduler address) the campaign's inputs
  (``scenario.toml``, ``nominal.npz``: plain data, checked against the sha256 the
  campaign's manifest records before a worker parses them) reach every worker once through a worker plugin,
  each run is flown in the worker's scratch directory, and its Parquet bytes come back
  to the client, which checks their sha256 and writes the run files atomically into the
  campaign directory. Either way the campaign directory is the client's ``--out``.

Importing this module does not import Dask: the plugin classes are created on first
use (:func:`__getattr__`), so that the command line stays fast without the extra. The
command line builds its options here (:func:`add_cli_options`) for ``lunarnav --help``, so
the campaign's modules are imported where they are used, not with this one.
"""

import hashlib
import os
import shutil
import time
import uuid
import warnings
from concurrent.futures import CancelledError

from lunarnav import provenance as _provenance
from lunarnav.errors import InputError
from validation.executors import THREAD_VARS, Executor, LocalProcessExecutor, limit_threads

#: How to get the optional dependency (part of every "not installed" message).
EXTRA_HINT = "install the optional extra: pip install 'lunarnav[distributed]'"
#: Name of the worker plugin pinning the numerical libraries to one thread.
PIN_PLUGIN_NAME = "lunarnav-pin-threads"


class DaskSetupError(InputError):
    """The Dask backend cannot run (its message says what to change)."""


class DistributedUnavailable(ImportError, DaskSetupError):
    """``dask.distributed`` is not installed."""


class WorkersLostError(RuntimeError):
    """Runs that Dask gave up on because every attempt lost its worker.

    ``indices`` lists them; the other runs of the campaign completed and are saved.
    """

    def __init__(self, indices, detail=""):
        self.indices = sorted(int(k) for k in indices)
        shown = ", ".join(str(k) for k in self.indices[:20])
        more = f" (+{len(self.indices) - 20} more)" if len(self.indices) > 20 else ""
        super().__init__(
            f"run(s) {shown}{more} lost their worker on every attempt (Dask's "
            f"allowed-failures reached{': ' + detail if detail else ''}); the other runs "
            "completed and are saved. Rerun the same campaign command to resume, or fly a "
            "lost run alone with --only K --workers 1 to see what kills its worker.")


def _distributed():
    """The ``distributed`` package, or :class:`DistributedUnavailable`."""
    try:
        import distributed  # optional: the distributed extra
    except ImportError as exc:
        raise DistributedUnavailable(
            f"the Dask backend needs dask.distributed ({exc}); {EXTRA_HINT}") from None
    return distributed


# ---------------------------------------------------------------- code identity
#: The code identity compared between client and workers (all the project's packages and
#: shipped data: :func:`lunarnav.provenance.code_hash`).
code_hash = _provenance.code_hash


def _worker_address():
    try:
        from distributed import get_worker  # optional: the distributed extra

        return get_worker().address
    except (ImportError, ValueError):
        return "this process"


def _execute(fn, index, expected_code):
    """Worker side: check the sources, then ``fn(index)``."""
    if expected_code is not None and code_hash() != expected_code:
        raise DaskSetupError(
            f"worker {_worker_address()} runs other lunarnav sources than the client "
            f"(code hash {code_hash()[:12]} vs {expected_code[:12]}); install the same "
            "version of the project on every worker machine")
    return fn(int(index))


def _run_staged(stage_name, scenario_hash, root_seed, t_end, files, index, expected_code,
                outputs=None, output_step=None):
    """Worker side of a shipped campaign run: fly it in the worker's staging directory,
    keeping the campaign's ``outputs`` and ``output_step``.

    Returns ``{"record": dict, "parquet": bytes or None, "residuals": bytes or None}`` and
    removes the local run files.
    """
    from distributed import get_worker  # optional: the distributed extra

    from validation.campaign_folder import residual_path, run_paths  # here: fast --help
    from validation.campaign_run import RunTask  # here: fast --help

    worker = get_worker()
    plugin = worker.plugins.get(stage_name)
    if plugin is None or getattr(plugin, "path", None) is None:
        raise DaskSetupError(f"worker {worker.address} has no staged campaign inputs "
                             f"({stage_name}); was the worker plugin removed?")
    task = RunTask(plugin.path, scenario_hash, root_seed, t_end, outputs=outputs,
                   output_step=output_step, files=files)
    record = _execute(task, index, expected_code)
    pq_path, js_path = run_paths(plugin.path, index)
    res_path = residual_path(plugin.path, index)
    data = residuals = None
    if record["status"] == 0:
        with open(pq_path, "rb") as fh:
            data = fh.read()
        if "residuals_sha256" in record:
            with open(res_path, "rb") as fh:
                residuals = fh.read()
    for path in (pq_path, js_path, res_path):
        if os.path.exists(path):
            os.unlink(path)
    return {"record": record, "parquet": data, "residuals": residuals}


def _store_shipped(out_dir, index, shipped):
    """Client side: write a shipped run's files into the campaign directory (as RunTask)."""
    from validation.campaign_folder import (RESIDUALS, atomic_write_bytes,  # here: fast --help
                                            atomic_write_json, residual_path, run_paths)

    record, data = shipped["record"], shipped["parquet"]
    if int(record.get("index", -1)) != int(index):
        raise RuntimeError(f"run {index}: the worker returned the record of run "
                           f"{record.get('index')}")
    pq_path, js_path = run_paths(out_dir, index)
    if record["status"] == 0:
        if data is None or hashlib.sha256(data).hexdigest() != record.get("sha256"):
            raise RuntimeError(f"run {index}: the Parquet bytes received do not match the "
                               "sha256 the worker recorded")
        atomic_write_bytes(pq_path, data)
        if "residuals_sha256" in record:
            res = shipped.get("residuals")
            if res is None or hashlib.sha256(res).hexdigest() != record["residuals_sha256"]:
                raise RuntimeError(f"run {index}: the residual bytes received do not match "
                                   "the sha256 the worker recorded")
            os.makedirs(os.path.join(out_dir, RESIDUALS), exist_ok=True)
            atomic_write_bytes(residual_path(out_dir, index), res)
    elif os.path.exists(pq_path):
        os.unlink(pq_path)
    atomic_write_json(js_path, record)
    return record


# ---------------------------------------------------------------- worker plugins
def _make_plugin_classes():
    from distributed.diagnostics.plugin import WorkerPlugin  # optional: the distributed extra

    class PinThreadsPlugin(WorkerPlugin):
        """Pin BLAS/OpenMP/numba to one thread in every worker (THREAD_VARS = 1).

        Effective for the libraries a worker has not loaded yet (a campaign's worker
        loads numba and the simulator with its first run); start remote workers with
        the variables already set (see docs/distributed.md) to cover numpy's BLAS too.
        """

        idempotent = True
        name = PIN_PLUGIN_NAME

        def setup(self, worker):
            limit_threads()

    class StagePlugin(WorkerPlugin):
        """The inputs of a campaign (scenario TOML and nominal record), staged on each worker.

        Written into the worker's local directory at setup (also on workers that join or
        restart later) and removed at teardown.
        """

        idempotent = True

        def __init__(self, name, files):
            self.name = name
            self.files = dict(files)
            self.path = None

        def setup(self, worker):
            from validation.campaign_folder import RUNS_DIR, atomic_write_bytes  # here: fast --help

            path = os.path.join(worker.local_directory, self.name)
            os.makedirs(os.path.join(path, RUNS_DIR), exist_ok=True)
            for fname, data in self.files.items():
                atomic_write_bytes(os.path.join(path, fname), data)
            self.path = path

        def teardown(self, worker):
            if self.path is not None:
                shutil.rmtree(self.path, ignore_errors=True)
                self.path = None

    PinThreadsPlugin.__module__ = StagePlugin.__module__ = __name__
    PinThreadsPlugin.__qualname__ = "PinThreadsPlugin"
    StagePlugin.__qualname__ = "StagePlugin"
    return {"PinThreadsPlugin": PinThreadsPlugin, "StagePlugin": StagePlugin}


def __getattr__(name):
    """``PinThreadsPlugin`` and ``StagePlugin``, created (importing Dask) on first access."""
    if name in ("PinThreadsPlugin", "StagePlugin"):
        _distributed()
        classes = _make_plugin_classes()
        globals().update(classes)
        return classes[name]
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


# ---------------------------------------------------------------- the executor
def _parse_address(scheduler):
    """(address, scheduler_file) of a ``--scheduler`` value."""
    text = str(scheduler).strip()
    if os.path.isfile(text):
        return None, text
    if "://" in text:
        proto, _, rest = text.partition("://")
        if proto and rest:
            return text, None
    elif ":" in text:
        host, _, port = text.rpartition(":")
        if host and port.isdigit():
            return "tcp://" + text, None
    raise DaskSetupError(f"--scheduler: expected tcp://HOST:PORT (or a scheduler file "
                         f"written by 'dask scheduler --scheduler-file'), got {scheduler!r}")


class DaskExecutor(Executor):
    """Monte Carlo runs on a Dask cluster.

    Parameters
    ----------
    scheduler : str, optional
        Address of a running scheduler, ``tcp://HOST:PORT`` (``HOST:PORT`` means tcp), or
        the path of a scheduler file.
    local_workers : int, optional
        Start a ``LocalCluster`` of this many worker processes, one thread each, every
        numerical library pinned to one thread (exactly one of ``scheduler``,
        ``local_workers``, ``client``).
    client : distributed.Client, optional
        Use this client (not closed by :meth:`close`).
    shared_fs : bool, optional
        True: the workers see the campaign directory at the same path and write the run
        files themselves. False: run files travel back to the client. Default: True for
        a local cluster, False otherwise.
    in_flight : int, optional
        Runs submitted at a time; default ``2 x`` the cluster's threads (at least 2).
    min_workers : int
        Wait at start until this many workers are connected (0: do not wait).
    timeout : float
        Seconds to wait for the scheduler connection and for ``min_workers``.
    check_code : bool
        Refuse to run on a worker whose project sources differ (:func:`code_hash`).
    cancel_retries : int
        Resubmissions of a run whose future was cancelled by the cluster (a scheduler
        restart); never used for a run that raised.
    cluster_kwargs : dict, optional
        Extra keyword arguments of ``LocalCluster``.
    """

    def __init__(self, scheduler=None, local_workers=None, client=None, shared_fs=None,
                 in_flight=None, min_workers=1, timeout=30.0, check_code=True,
                 cancel_retries=3, cluster_kwargs=None):
        given = sum(x is not None for x in (scheduler, local_workers, client))
        if given != 1:
            raise DaskSetupError("give exactly one of scheduler (--scheduler ADDRESS), "
                                 "local_workers (--dask-local N) or client")
        if in_flight is not None and int(in_flight) < 1:
            raise DaskSetupError(f"in_flight must be >= 1, got {in_flight}")
        self._in_flight = None if in_flight is None else int(in_flight)
        self._check_code = bool(check_code)
        self._cancel_retries = int(cancel_retries)
        self._cluster = None
        self._own_client = client is None
        self._stages = set()
        self._nthreads_at = -1.0
        self._nthreads = 0
        distributed = _distributed()
        if local_workers is not None:
            n = int(local_workers)
            if n < 1 or n != local_workers:
                raise DaskSetupError(f"--dask-local must be an integer >= 1, got "
                                     f"{local_workers}")
            limit_threads()  # inherited by the spawned workers before they import numpy
            kwargs = {"dashboard_address": None}
            kwargs.update(cluster_kwargs or {})
            kwargs.update(n_workers=n, threads_per_worker=1, processes=True,
                          env={name: "1" for name in THREAD_VARS})
            self._cluster = distributed.LocalCluster(**kwargs)
            client = distributed.Client(self._cluster)
            self.shared_fs = True if shared_fs is None else bool(shared_fs)
            self.address = self._cluster.scheduler_address
        elif scheduler is not None:
            address, sched_file = _parse_address(scheduler)
            try:
                if sched_file is not None:
                    client = distributed.Client(scheduler_file=sched_file, timeout=timeout)
                else:
                    client = distributed.Client(address, timeout=timeout)
            except (OSError, TimeoutError) as exc:
                raise DaskSetupError(
                    f"--scheduler: cannot connect to the Dask scheduler at {scheduler} "
                    f"({exc}); start one with 'dask scheduler' and workers with "
                    f"'dask worker {address or 'ADDRESS'}'") from None
            self.shared_fs = False if shared_fs is None else bool(shared_fs)
            self.address = client.scheduler.address
        else:
            self.shared_fs = False if shared_fs is None else bool(shared_fs)
            self.address = client.scheduler.address
        self._client = client
        try:
            client.register_plugin(__getattr__("PinThreadsPlugin")(), name=PIN_PLUGIN_NAME)
            if min_workers:
                try:
                    client.wait_for_workers(int(min_workers), timeout=timeout)
                except TimeoutError:
                    raise DaskSetupError(
                        f"no Dask worker joined the scheduler at {self.address} within "
                        f"{timeout:g} s; start workers with 'dask worker {self.address} "
                        "--nthreads 1'") from None
            threads = client.nthreads()
            if any(v > 1 for v in threads.values()):
                warnings.warn("some Dask workers run several threads; runs of a campaign "
                              "are single-threaded and best spread over processes: start "
                              "workers with 'dask worker ADDRESS --nworkers N --nthreads 1'",
                              RuntimeWarning, stacklevel=2)
        except BaseException:
            self.close()
            raise

    # -- properties
    @property
    def client(self):
        """The ``distributed.Client`` in use."""
        return self._client

    @property
    def cluster(self):
        """The ``LocalCluster`` started by this executor, or None."""
        return self._cluster

    @property
    def workers(self):
        """Threads of the cluster now (runs executed at once), at least 1."""
        return max(1, self._threads(refresh=True))

    def _threads(self, refresh=False):
        now = time.monotonic()
        if refresh or now - self._nthreads_at > 1.0:
            self._nthreads = int(sum(self._client.nthreads().values()))
            self._nthreads_at = now
        return self._nthreads

    def _limit(self):
        if self._in_flight is not None:
            return self._in_flight
        return max(2, 2 * self._threads())

    # -- shipping a campaign's inputs
    def _stage(self, task):
        """Register the worker plugin holding ``task``'s campaign inputs; its name."""
        from validation.campaign_folder import SETUP_FILES, verified_bytes  # here: fast --help

        files = {}
        h = hashlib.sha256()
        for fname in SETUP_FILES:
            files[fname] = verified_bytes(os.path.join(task.out_dir, fname),
                                          task.files.get(fname))
            h.update(files[fname])
        name = f"lunarnav-stage-{h.hexdigest()[:20]}"
        if name not in self._stages:
            self._client.register_plugin(__getattr__("StagePlugin")(name, files), name=name)
            self._stages.add(name)
        return name

    # -- the interface
    def map_runs(self, fn, run_indices):
        """Yield ``(index, fn(index))`` in completion order, each index exactly once.

        Raises what ``fn`` raised (not retried), or :class:`WorkersLostError` at the end
        for runs that lost their worker on every attempt.
        """
        from distributed import as_completed  # optional: the distributed extra
        from distributed.scheduler import KilledWorker  # optional: the distributed extra

        from validation.campaign_run import RunTask  # here: fast --help

        client = self._client
        expected = code_hash() if self._check_code else None
        if not self.shared_fs and isinstance(fn, RunTask):
            stage = self._stage(fn)

            def submit(k, key):
                return client.submit(_run_staged, stage, fn.scenario_hash, fn.root_seed,
                                     fn.t_end, fn.files, k, expected, fn.outputs,
                                     fn.output_step, key=key, pure=False, retries=0)

            def finish(k, res):
                return _store_shipped(fn.out_dir, k, res)
        else:
            def submit(k, key):
                return client.submit(_execute, fn, k, expected, key=key, pure=False,
                                     retries=0)

            def finish(k, res):
                return res

        token = uuid.uuid4().hex[:12]
        # the indices are drawn as slots free up (a range of 10**9 runs is never listed);
        # each is submitted once, in order
        source = iter(run_indices)
        seen = set()
        pending = {}  # future key -> (index, attempt, future)
        done = set()
        lost = {}
        ac = as_completed()

        def launch(k, attempt):
            fut = submit(k, f"lunarnav-run-{k}-{token}-{attempt}")
            pending[fut.key] = (k, attempt, fut)
            ac.add(fut)

        def refill():
            limit = self._limit()
            while len(pending) < limit:
                k = next((int(k) for k in source if int(k) not in seen), None)
                if k is None:
                    return
                seen.add(k)
                launch(k, 0)

        try:
            refill()
            for fut in ac:
                k, attempt, _ = pending.pop(fut.key)
                try:
                    if fut.status == "cancelled":
                        raise CancelledError(fut.key)
                    res = fut.result()
                except KilledWorker as exc:
                    lost[k] = str(exc)
                    res = None
                except CancelledError:
                    if attempt >= self._cancel_retries:
                        raise RuntimeError(f"run {k}: its task was cancelled by the cluster "
                                           f"{attempt + 1} times") from None
                    launch(k, attempt + 1)
                    continue
                finally:
                    del fut
                if k not in lost and k not in done:
                    done.add(k)
                    out = finish(k, res)
                    del res
                    refill()
                    yield k, out
                else:
                    refill()
        finally:
            leftover = [f for (_, _, f) in pending.values()]
            pending.clear()
            if leftover:
                try:
                    client.cancel(leftover)
                except Exception:  # the cluster may already be gone
                    pass
        if lost:
            raise WorkersLostError(lost, next(iter(lost.values())).splitlines()[0])

    def close(self):
        """Remove the staged inputs from the workers, close the client and the local cluster."""
        client, self._client = getattr(self, "_client", None), None
        if client is not None:
            for name in sorted(self._stages):
                try:
                    client.unregister_worker_plugin(name)
                except Exception:  # a worker that is gone has nothing to remove
                    pass
            self._stages.clear()
            if self._own_client:
                client.close()
        cluster, self._cluster = self._cluster, None
        if cluster is not None:
            cluster.close()


# ---------------------------------------------------------------- command line
def add_cli_options(parser):
    """Add ``--scheduler ADDRESS`` / ``--dask-local N`` (mutually exclusive) and ``--shared-fs``."""
    grp = parser.add_mutually_exclusive_group()
    grp.add_argument("--scheduler", default=None, metavar="ADDRESS",
                     help="run on a Dask cluster: scheduler address tcp://HOST:8786 or a "
                          f"scheduler file ({EXTRA_HINT})")
    grp.add_argument("--dask-local", dest="dask_local", default=None, metavar="N",
                     help="run on a Dask LocalCluster of N single-threaded worker processes")
    parser.add_argument("--shared-fs", dest="shared_fs", action="store_true",
                        help="with --scheduler: the workers see --out at the same path "
                             "(shared file system) and write the run files there directly")
    return parser


def executor_from_options(args, default_workers):
    """The executor chosen by the options of :func:`add_cli_options`.

    ``--scheduler`` or ``--dask-local`` give a :class:`DaskExecutor`; otherwise a
    :class:`validation.executors.LocalProcessExecutor` of ``default_workers`` processes
    (``--workers`` keeps meaning local processes and cannot be combined with Dask).
    Raises ValueError naming the option at fault.
    """
    scheduler = getattr(args, "scheduler", None)
    local = getattr(args, "dask_local", None)
    if scheduler is not None and local is not None:
        raise DaskSetupError("--scheduler and --dask-local are mutually exclusive")
    if scheduler is None and local is None:
        if getattr(args, "shared_fs", False):
            raise DaskSetupError("--shared-fs applies to --scheduler only")
        return LocalProcessExecutor(default_workers,
                                    preload=("truth_sim.preload", "validation.campaign"))
    if getattr(args, "workers", None) is not None:
        opt = "--scheduler" if scheduler is not None else "--dask-local"
        raise DaskSetupError(f"--workers sets local worker processes; with {opt} the Dask "
                             "workers run the campaign (drop --workers)")
    if local is not None:
        try:
            n = int(local)
        except (TypeError, ValueError):
            raise DaskSetupError(f"--dask-local: expected a number of workers, got "
                                 f"{local!r}") from None
        if n < 1:
            raise DaskSetupError(f"--dask-local must be >= 1, got {n}")
        return DaskExecutor(local_workers=n)
    return DaskExecutor(scheduler=scheduler, shared_fs=True if args.shared_fs else None)
