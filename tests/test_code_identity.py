"""One code identity: it names every result, and numba's compiled kernels are keyed by it.

The edit tests work on a temporary copy of the packages (never the working tree): a
callee model in a file other than its callers' is changed, and the callers' results must
change with it; restored, the original numbers return bit-identically from the cache.
"""

import json
import os
import pathlib
import shutil
import subprocess
import sys
import time

import pytest

from lunarnav import provenance

ROOT = pathlib.Path(__file__).resolve().parents[1]
GRAVITY = "lunarnav/models/gravity.py"
#: The J2 term of the scalar gravity model, and the same term 20 times larger.
J2_LINE = "    k = 1.5 * j2 * mu * r_ref * r_ref / (r2 * r3)\n"
J2_EDIT = "    k = 20.0 * 1.5 * j2 * mu * r_ref * r_ref / (r2 * r3)\n"


# --------------------------------------------------------------------------- helpers
def _copy_packages(dest):
    """The project's packages copied under ``dest`` (no caches); ``{package: path}``."""
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", "*.nbi", "*.nbc")
    roots = {}
    for pkg in provenance.PACKAGES:
        roots[pkg] = dest / pkg
        shutil.copytree(ROOT / pkg, roots[pkg], ignore=ignore)
    return roots


def _env(copy_root, tmp):
    env = {k: v for k, v in os.environ.items() if not k.startswith("NUMBA_")}
    env.update(PYTHONPATH=str(copy_root), LUNARNAV_NUMBA_CACHE_DIR=str(tmp / "numba"),
               LUNARNAV_CACHE_DIR=str(tmp / "nominal"), PYTHONDONTWRITEBYTECODE="1")
    return env


def _probe(code, copy_root, tmp, timeout=1800):
    """Run ``code`` in a fresh interpreter on the copy; its last stdout line as JSON."""
    prelude = ("import json, pathlib, sys\n"
               "import lunarnav\n"
               f"assert pathlib.Path(lunarnav.__file__).is_relative_to({str(copy_root)!r}), "
               "lunarnav.__file__\n")
    out = subprocess.run([sys.executable, "-c", prelude + code], cwd=copy_root,
                         env=_env(copy_root, tmp), capture_output=True, text=True,
                         timeout=timeout)
    assert out.returncode == 0, out.stderr[-4000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


def _edit(path, old, new):
    text = path.read_text()
    assert text.count(old) == 1, f"{path}: the line to edit is not there once"
    path.write_text(text.replace(old, new))


def _compiled_files(cache_root):
    """{path: mtime_ns} of numba's compiled-code files under ``cache_root``."""
    return {str(p): p.stat().st_mtime_ns for p in pathlib.Path(cache_root).rglob("*.nbc")}


# --------------------------------------------------------------------------- the hash
def test_code_hash_is_the_hash_of_the_installed_sources():
    assert provenance.code_hash() == provenance.hash_sources(provenance.package_roots())
    names = [rel for rel, _ in provenance.source_files()]
    assert "lunarnav/scenarios/high.toml" in names and "lincov/engine.py" in names
    assert "truth_sim/simulator.py" in names and "validation/campaign.py" in names
    assert all(rel.endswith((".py", ".toml")) and "__pycache__" not in rel for rel in names)


def test_code_hash_changes_with_any_module_or_scenario_and_not_otherwise(tmp_path):
    roots = _copy_packages(tmp_path)
    base = provenance.hash_sources(roots)
    assert base == provenance.code_hash()  # same content, other place: same identity

    # not part of the identity: times, caches, byte code, other files
    engine = roots["lincov"] / "engine.py"
    os.utime(engine, (time.time() + 100.0, time.time() + 100.0))
    (roots["truth_sim"] / "__pycache__").mkdir()
    (roots["truth_sim"] / "__pycache__" / "simulator.py").write_text("x = 1\n")
    (roots["lincov"] / "notes.txt").write_text("notes\n")
    (roots["lincov"] / "engine.pyc").write_bytes(b"\0")
    assert provenance.hash_sources(roots) == base

    def changed(path, new_text):
        old = path.read_text() if path.exists() else None
        path.write_text(new_text)
        h = provenance.hash_sources(roots)
        if old is None:
            path.unlink()
        else:
            path.write_text(old)
        assert provenance.hash_sources(roots) == base
        return h != base

    for pkg in provenance.PACKAGES:  # every package, lincov and validation included
        init = roots[pkg] / "__init__.py"
        assert changed(init, init.read_text() + " \n"), f"{pkg}: whitespace is a change"
    assert changed(roots["lunarnav"] / "models" / "gravity.py",
                   (roots["lunarnav"] / "models" / "gravity.py").read_text()
                   .replace(J2_LINE, J2_EDIT))
    high = roots["lunarnav"] / "scenarios" / "high.toml"
    assert changed(high, high.read_text() + "\n# a comment\n")
    assert changed(roots["lincov"] / "extra.py", "")  # a new module
    # a file moved to another name with the same bytes is another identity
    src = roots["flight_sw"] / "starcam.py"
    text = src.read_text()
    src.unlink()
    (roots["flight_sw"] / "starcam2.py").write_text(text)
    assert provenance.hash_sources(roots) != base


# --------------------------------------------------------------------------- kernel keys
#: Files whose edit must recompile no kernel: the command line, the reports, the
#: statistics, a scenario file.
NO_KERNEL_FILES = ("lunarnav_cli/main.py", "validation/report.py", "validation/statistics.py",
                   "lunarnav/scenarios/high.toml")


def _kernel_modules(modules):
    """The project modules that define cached numba kernels."""
    return sorted(name for name, path in modules.items()
                  if "cache=True" in pathlib.Path(path).read_text())


def _module_keys(roots):
    modules = provenance.module_files(roots)
    return {name: provenance.hash_modules(provenance.reachable_modules(name, modules), modules)
            for name in _kernel_modules(modules)}


def test_import_statements_read_like_the_full_parse():
    """The fast reading of import statements finds every import the full parse finds."""
    import ast

    modules = provenance.module_files()
    for name, path in modules.items():
        tree = ast.parse(pathlib.Path(path).read_text())
        full = [n for n in ast.walk(tree) if isinstance(n, (ast.Import, ast.ImportFrom))]
        assert (provenance.imported_modules(name, path, modules, full)
                <= provenance.imported_modules(name, path, modules)), name


REACH_PROBE = """
import importlib, json, sys
from lunarnav import provenance
names = json.loads(sys.argv[1])
project = set(provenance.module_files())
out = {}
for name in names:
    for mod in [m for m in sys.modules if m.split('.')[0] in provenance.PACKAGES]:
        if mod not in ('lunarnav', 'lunarnav.provenance', 'lunarnav.kernel_cache'):
            del sys.modules[mod]
    importlib.import_module(name)
    # lunarnav.kernel_cache is numba's cache locator, loaded by numba: not kernel code
    out[name] = sorted(m for m in sys.modules if m in project and m != 'lunarnav.kernel_cache')
print(json.dumps(out))
"""


def test_a_kernel_module_key_covers_every_module_its_import_loads():
    """Checked against Python itself: whatever importing a kernel module loads of the
    project is in the set its key hashes."""
    modules = provenance.module_files()
    names = _kernel_modules(modules)
    assert {"truth_sim.kernel", "lincov.loop", "lunarnav.models.gravity",
            "flight_sw.ekf", "lunarnav.rotations"} <= set(names)
    out = subprocess.run([sys.executable, "-c", REACH_PROBE, json.dumps(names)],
                         capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    loaded = json.loads(out.stdout.strip().splitlines()[-1])
    for name in names:
        missing = set(loaded[name]) - provenance.reachable_modules(name, modules)
        assert not missing, f"{name}: imports {sorted(missing)} outside its key"


def test_module_keys_change_only_for_the_kernels_that_reach_an_edit(tmp_path):
    roots = _copy_packages(tmp_path)
    base = _module_keys(roots)
    assert base == {name: provenance.module_key(name) for name in base}
    for rel in NO_KERNEL_FILES:
        path = tmp_path / rel
        text = path.read_text()
        path.write_text(text + "\n# an edit\n")
        assert _module_keys(roots) == base, f"editing {rel} changed a kernel key"
        path.write_text(text)
    gravity = roots["lunarnav"] / "models" / "gravity.py"
    _edit(gravity, J2_LINE, J2_EDIT)
    edited = _module_keys(roots)
    changed = {name for name in base if edited[name] != base[name]}
    modules = provenance.module_files(roots)
    assert changed == {name for name in base
                       if "lunarnav.models.gravity" in provenance.reachable_modules(name, modules)}
    assert {"lunarnav.models.gravity", "lunarnav.models.integrators", "truth_sim.dynamics",
            "truth_sim.kernel", "flight_sw.navigation", "lincov.loop",
            "trajectory.design"} <= changed
    assert not {"lunarnav.rotations", "lunarnav.covariance", "lunarnav.discretize",
                "lunarnav.linalg", "lunarnav.models.markov"} & changed
    gravity.write_text(gravity.read_text().replace(J2_EDIT, J2_LINE))
    assert _module_keys(roots) == base


# --------------------------------------------------------------------------- the cache
def test_kernels_are_cached_under_their_module_key():
    root = provenance.configure_numba_cache()
    import numba

    from lunarnav import kernel_cache
    from truth_sim.kernel import _run_kernel

    assert os.environ["NUMBA_CACHE_LOCATOR_CLASSES"].split(",")[0] == provenance.PROJECT_LOCATOR
    assert numba.config.CACHE_LOCATOR_CLASSES == os.environ["NUMBA_CACHE_LOCATOR_CLASSES"]
    key = provenance.module_key("truth_sim.kernel")
    assert _run_kernel.stats.cache_path == kernel_cache.kernel_dir("truth_sim.kernel") == \
        os.path.join(root, "truth_sim.kernel", key[:provenance.DIR_HASH_CHARS])


ENTRY_POINTS = {
    "command line": "from lunarnav_cli.main import main",
    "truth_sim": "import truth_sim.simulator",
    "flight_sw": "import flight_sw.ekf",
    "lincov": "import lincov.engine",
    "validation": "import validation.campaign, validation.dask_executor",
    "numba imported first (a notebook)": "import numba\nimport truth_sim.dynamics",
    "a shared model alone": "import lunarnav.models.gravity",
}
DISPATCHERS = """
import numba, os
from lunarnav import provenance
import importlib
for name in ('truth_sim.simulator', 'flight_sw.ekf', 'lincov.engine', 'lunarnav.models.gravity',
             'truth_sim.dynamics', 'flight_sw.navigation', 'lunarnav.covariance'):
    importlib.import_module(name)
from lunarnav import kernel_cache
paths = {}
for mod in [m for n, m in list(sys.modules.items()) if n.split('.')[0] in provenance.PACKAGES]:
    for obj in vars(mod).values():
        stats = getattr(obj, 'stats', None)
        if isinstance(obj, numba.core.registry.CPUDispatcher) and stats is not None:
            owner = provenance.module_of_file(obj.py_func.__code__.co_filename)
            paths[stats.cache_path] = kernel_cache.kernel_dir(owner)
print(json.dumps({'root': provenance.kernel_cache_root(), 'paths': paths,
                  'config': numba.config.CACHE_LOCATOR_CLASSES}))
"""


@pytest.mark.parametrize("entry", sorted(ENTRY_POINTS))
def test_every_path_into_the_code_keys_numba_by_the_module_keys(entry, tmp_path):
    """Whatever is imported first, every compiled function of the project caches in the
    folder of its module's key (workers and pytest import the same packages)."""
    out = subprocess.run(
        [sys.executable, "-c", "import json, sys\n" + ENTRY_POINTS[entry] + DISPATCHERS],
        cwd=tmp_path, capture_output=True, text=True, timeout=300,
        env=dict({k: v for k, v in os.environ.items() if not k.startswith("NUMBA_")},
                 LUNARNAV_NUMBA_CACHE_DIR=str(tmp_path / "numba")))
    assert out.returncode == 0, out.stderr[-3000:]
    got = json.loads(out.stdout.strip().splitlines()[-1])
    assert got["root"] == str(tmp_path / "numba")
    assert got["config"].startswith(provenance.PROJECT_LOCATOR + ",")
    assert len(set(got["paths"].values())) >= 5
    for path, expected in got["paths"].items():
        assert path == expected and path.startswith(got["root"] + os.sep)


def test_worker_processes_inherit_the_cache_locator(tmp_path):
    from validation.executors import LocalProcessExecutor

    ex = LocalProcessExecutor(workers=1)
    try:
        got = dict(ex.map_runs(_worker_cache_dir, [0]))
    finally:
        ex.close()
    from truth_sim.dynamics import translational_accel

    assert got[0] == (translational_accel.stats.cache_path, provenance.code_hash())


def _worker_cache_dir(index):
    from lunarnav import provenance as p
    from truth_sim.dynamics import translational_accel

    return translational_accel.stats.cache_path, p.code_hash()


def test_old_identities_are_pruned(tmp_path):
    now = time.time()
    ages = {"a": 10, "b": 20, "c": 30, "d": 40, "e": 50, "f": 0.1}  # hours since last use
    for name, hours in ages.items():
        d = tmp_path / name
        d.mkdir()
        marker = d / provenance.USED_MARKER
        marker.write_text("")
        os.utime(marker, (now - hours * 3600.0, now - hours * 3600.0))
    (tmp_path / "cur").mkdir()
    (tmp_path / "stray.txt").write_text("")
    removed = provenance.prune_cache(tmp_path, "cur", keep=3, grace_s=3600.0, now=now)
    # kept: the current one, and the two most recently used others; 'f' is within grace
    assert sorted(removed) == ["b", "c", "d", "e"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a", "cur", "f", "stray.txt"]
    assert provenance.prune_cache(tmp_path, "cur", keep=3, now=now) == []
    # the earlier layout's folders (16 hex digits) alone
    for k, name in enumerate(["0123456789abcdef", "fedcba9876543210", "truth_sim.dynamics"]):
        (tmp_path / name).mkdir()
        os.utime(tmp_path / name, (now - 86400.0 * (k + 1), now - 86400.0 * (k + 1)))
    assert provenance.prune_cache(tmp_path, None, keep=0, now=now,
                                  only=provenance.OLD_LAYOUT) == ["0123456789abcdef",
                                                                  "fedcba9876543210"]
    assert (tmp_path / "truth_sim.dynamics").is_dir() and (tmp_path / "a").is_dir()


def test_first_use_of_a_module_prunes_its_old_keys_and_marks_use(tmp_path):
    root = tmp_path / "numba"
    group = root / "lunarnav.rotations"
    group.mkdir(parents=True)
    old = time.time() - 10 * 86400.0
    for k in range(6):
        d = group / f"old{k}"
        d.mkdir()
        os.utime(d, (old + k, old + k))
    other = root / "lunarnav.linalg" / "old"  # another module's keys are not touched
    other.mkdir(parents=True)
    os.utime(other, (old, old))
    code = ("import json, os\nimport lunarnav.rotations as r\n"
            "path = r.skew.stats.cache_path\n"
            "print(json.dumps([path, sorted(os.listdir(os.path.dirname(path)))]))")
    out = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True,
                         text=True, timeout=120,
                         env=dict(os.environ, LUNARNAV_NUMBA_CACHE_DIR=str(root)))
    assert out.returncode == 0, out.stderr
    path, names = json.loads(out.stdout)
    assert os.path.dirname(path) == str(group)
    assert os.path.exists(os.path.join(path, provenance.USED_MARKER))
    keep = provenance.KEEP_IDENTITIES
    assert names == sorted([os.path.basename(path)] + [f"old{k}" for k in range(6 - keep + 1, 6)])
    assert other.is_dir()


def test_unwritable_cache_root_is_reported_and_never_falls_back_to_the_sources(tmp_path):
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    code = ("import json, os, warnings\nwarnings.simplefilter('always')\n"
            "import lunarnav\nfrom lunarnav import provenance as p\n"
            "import truth_sim.dynamics as d\n"
            "print(json.dumps([p.kernel_cache_root(), d.translational_accel.stats.cache_path]))")
    out = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True,
                         text=True, timeout=300,
                         env=dict(os.environ, LUNARNAV_NUMBA_CACHE_DIR=str(blocker / "sub")))
    assert out.returncode == 0, out.stderr
    assert "cannot write the compiled-kernel cache" in out.stderr
    assert provenance.CACHE_ENV in out.stderr
    used, kernel = json.loads(out.stdout.strip().splitlines()[-1])
    assert not used.startswith(str(blocker)) and kernel.startswith(used + os.sep)
    key = provenance.module_key("truth_sim.dynamics")
    assert kernel.endswith(os.path.join("truth_sim.dynamics", key[:provenance.DIR_HASH_CHARS]))
    assert "__pycache__" not in kernel


# --------------------------------------------------------------------------- edits
SMALL_PROBE = """
import numpy as np
from lunarnav import kernel_cache
from lunarnav.constants import GM_MOON, J2_MOON, R_J2_MOON
from lunarnav.models.gravity import gravity_accel
from lunarnav.rotations import skew
from truth_sim.dynamics import translational_accel
r = np.array([1.2e6, 0.9e6, 1.1e6])
z = np.zeros(3)
a = translational_accel(r, z, z, z, GM_MOON, J2_MOON, R_J2_MOON)
g = gravity_accel(r, GM_MOON, J2_MOON, R_J2_MOON)
s = skew(r)
def count(f, what):
    return sum(getattr(f.stats, what).values())
print(json.dumps({'a': a.tolist(), 'g': g.tolist(), 's': s.tolist(),
                  'compiled': kernel_cache.compile_count(),
                  'misses': count(translational_accel, 'cache_misses'),
                  'hits': count(translational_accel, 'cache_hits'),
                  'skew_misses': count(skew, 'cache_misses'),
                  'skew_hits': count(skew, 'cache_hits')}))
"""
WARM = {"compiled": 0, "misses": 0, "hits": 1, "skew_misses": 0, "skew_hits": 1}


def test_edits_recompile_only_the_kernels_that_reach_them(tmp_path):
    """The kernel calling the gravity model lives in another file (truth_sim/dynamics.py):
    numba's own cache, keyed on the caller's file, would load the stale machine code. An
    edit of the command line, the report, the statistics or a scenario compiles nothing;
    an edit of the gravity model recompiles its callers and not the rotations; restored,
    the original numbers come back bit for bit from the cache."""
    copy_root = tmp_path / "src"
    roots = _copy_packages(copy_root)
    gravity = roots["lunarnav"] / "models" / "gravity.py"
    original = gravity.read_text()

    first = _probe(SMALL_PROBE, copy_root, tmp_path)
    assert first["compiled"] > 0 and first["misses"] == 1 and first["skew_misses"] == 1
    again = _probe(SMALL_PROBE, copy_root, tmp_path)
    assert again == dict(first, **WARM)
    before = _compiled_files(tmp_path / "numba")

    for rel in NO_KERNEL_FILES:
        path = copy_root / rel
        path.write_text(path.read_text() + "\n# an edit\n")
    assert _probe(SMALL_PROBE, copy_root, tmp_path) == again  # zero compilations
    assert _compiled_files(tmp_path / "numba") == before
    for rel in NO_KERNEL_FILES:
        path = copy_root / rel
        path.write_text(path.read_text().replace("\n# an edit\n", ""))

    _edit(gravity, J2_LINE, J2_EDIT)
    edited = _probe(SMALL_PROBE, copy_root, tmp_path)
    assert edited["misses"] == 1  # the caller compiled afresh for its new key
    assert edited["skew_misses"] == 0 and edited["skew_hits"] == 1  # the rotations not
    assert edited["a"] != first["a"] and edited["g"] != first["g"]
    assert edited["a"] == edited["g"]  # the caller sees the edited callee
    assert edited["s"] == first["s"]

    gravity.write_text(original)  # restored (a new modification time, the same bytes)
    before = _compiled_files(tmp_path / "numba")
    restored = _probe(SMALL_PROBE, copy_root, tmp_path)
    assert restored == again
    assert _compiled_files(tmp_path / "numba") == before  # nothing compiled again
    # one folder per key of each module that reached the edit
    assert len(os.listdir(tmp_path / "numba" / "truth_sim.dynamics")) == 2
    assert len(os.listdir(tmp_path / "numba" / "lunarnav.rotations")) == 1


FULL_PROBE = """
import hashlib
import numpy as np
from lincov import run_lincov, studies
from lunarnav.scenario import load_scenario
from trajectory.design import build_nominal
from truth_sim.kernel import _run_kernel
from truth_sim.simulator import prepare, simulate_run
from lunarnav import kernel_cache
sc = load_scenario('high')
nom = build_nominal(sc)
res = simulate_run(prepare(sc, nominal=nom), 0, 1)
assert res.ok, res.error
lc = studies.history_frame(run_lincov(sc)).to_numpy()
def digest(*arrays):
    h = hashlib.sha256()
    for x in arrays:
        h.update(np.ascontiguousarray(x).tobytes())
    return h.hexdigest()
print(json.dumps({'mc': digest(res.table), 'lincov': digest(lc),
                  'nominal': digest(nom.t, nom.r_i, nom.v_i, nom.a_thrust_i, nom.q_i_l),
                  'compiled': kernel_cache.compile_count(),
                  'kernel_misses': sum(_run_kernel.stats.cache_misses.values()),
                  'kernel_hits': sum(_run_kernel.stats.cache_hits.values())}))
"""


@pytest.mark.slow
def test_edited_gravity_changes_mc_lincov_and_nominal(tmp_path):
    """The acceptance scenario in full: compiles the whole project twice (a few minutes);
    an edit of the command line, the report, the statistics and a scenario file between
    compiles nothing."""
    copy_root = tmp_path / "src"
    roots = _copy_packages(copy_root)
    gravity = roots["lunarnav"] / "models" / "gravity.py"
    original = gravity.read_text()

    first = _probe(FULL_PROBE, copy_root, tmp_path)
    assert first["compiled"] > 0
    for rel in NO_KERNEL_FILES:
        path = copy_root / rel
        path.write_text(path.read_text() + "\n# an edit\n")
    assert _probe(FULL_PROBE, copy_root, tmp_path) == dict(first, compiled=0, kernel_misses=0,
                                                          kernel_hits=1)
    _edit(gravity, J2_LINE, J2_EDIT)
    edited = _probe(FULL_PROBE, copy_root, tmp_path)
    for key in ("mc", "lincov", "nominal"):
        assert edited[key] != first[key], f"{key} did not change with the gravity model"
    assert edited["kernel_misses"] == 1

    gravity.write_text(original)
    before = _compiled_files(tmp_path / "numba")
    restored = _probe(FULL_PROBE, copy_root, tmp_path)
    assert restored == dict(first, compiled=0, kernel_misses=0, kernel_hits=1)
    assert _compiled_files(tmp_path / "numba") == before
