"""Compiling ahead: the compile notice, compile time beside run time, ``lunarnav compile``."""

import json
import os
import pathlib
import subprocess
import sys

import pytest

from lunarnav import kernel_cache, provenance
from lunarnav_cli.main import main
from validation import kernels

ROOT = pathlib.Path(__file__).resolve().parents[1]


def test_unknown_groups_are_refused_before_any_work(capsys):
    with pytest.raises(ValueError, match="unknown kernel group 'nope'"):
        kernels.cold_groups(["mc", "nope"])
    assert main(["compile", "--groups", "mc,nope"]) == 2
    assert "--groups: unknown group(s) nope; known: mc, lincov" in capsys.readouterr().err


NOTICE_PROBE = """
import io, json, sys
from lunarnav import provenance
stream = io.StringIO()
provenance.announce_compiles(stream)
import numpy as np
from lunarnav import kernel_cache
from lunarnav.rotations import skew
skew(np.ones(3))
print(json.dumps({'notice': stream.getvalue(), 'compiled': kernel_cache.compile_count(),
                  'compile_s': kernel_cache.compile_seconds(),
                  'profile': kernel_cache.compile_profile()}))
"""


def test_the_notice_comes_once_before_compiling_and_never_on_a_warm_cache(tmp_path):
    env = dict({k: v for k, v in os.environ.items() if not k.startswith("NUMBA_")},
               LUNARNAV_NUMBA_CACHE_DIR=str(tmp_path / "numba"))

    def probe():
        out = subprocess.run([sys.executable, "-c", NOTICE_PROBE], cwd=tmp_path, env=env,
                             capture_output=True, text=True, timeout=300)
        assert out.returncode == 0, out.stderr[-3000:]
        return json.loads(out.stdout.strip().splitlines()[-1])

    cold = probe()
    assert cold["compiled"] >= 1 and cold["compile_s"] > 0.0
    lines = cold["notice"].splitlines()
    assert len(lines) == 1 and lines[0].startswith(
        "compiling the numba kernels for this code version: first run after install or an edit")
    # the estimate: the measured figure of the cold module in use (the rotations)
    want = round(kernel_cache.COMPILE_S["lunarnav.rotations"])
    assert lines[0].endswith(f", about {want} s")
    assert set(cold["profile"]) >= {"lunarnav.rotations.skew"}
    assert cold["profile"]["lunarnav.rotations.skew"][2] == 1  # one signature
    assert sum(w for w, _, _ in cold["profile"].values()) <= cold["compile_s"] * 1.001
    assert all(cpu > 0.0 for _, cpu, _ in cold["profile"].values())
    warm = probe()
    assert warm == {"notice": "", "compiled": 0, "compile_s": 0.0, "profile": {}}


def test_cold_means_nothing_compiled_for_the_current_sources(tmp_path, monkeypatch):
    monkeypatch.setattr(provenance, "_CONFIGURED", str(tmp_path))
    monkeypatch.setattr(kernel_cache, "_PREPARED", {})
    assert kernel_cache.is_cold("lunarnav.rotations")
    path = pathlib.Path(kernel_cache.kernel_dir("lunarnav.rotations"))
    path.mkdir(parents=True)
    (path / provenance.USED_MARKER).write_text("")
    assert kernel_cache.is_cold("lunarnav.rotations")
    (path / "rotations.skew-25.py311.nbi").write_bytes(b"")
    assert not kernel_cache.is_cold("lunarnav.rotations")
    assert kernels.cold_groups(["mc"]) == ["mc"]  # the simulator's folder is empty


AFTER_COMPILE = """
import json
from lunarnav import kernel_cache
from lunarnav.scenario import load_scenario
from lincov import run_lincov
from trajectory.design import build_nominal
from truth_sim.simulator import prepare, simulate_run
sc = load_scenario('high')
nom = build_nominal(sc)
res = simulate_run(prepare(sc, t_end=5.0, nominal=nom), 0, 1)
run_lincov(sc, nominal=nom)
print(json.dumps({'ok': bool(res.ok), 'compiled': kernel_cache.compile_count()}))
"""


@pytest.mark.slow
def test_lunarnav_compile_leaves_nothing_to_compile(tmp_path):
    """On an empty cache ``lunarnav compile`` compiles both groups (in two processes);
    a Monte Carlo run and a LinCov run after it compile nothing."""
    env = dict({k: v for k, v in os.environ.items() if not k.startswith("NUMBA_")},
               LUNARNAV_NUMBA_CACHE_DIR=str(tmp_path / "numba"),
               LUNARNAV_CACHE_DIR=str(tmp_path / "nominal"))
    out = subprocess.run([sys.executable, "-m", "lunarnav", "compile", "--json"], cwd=tmp_path,
                         env=env, capture_output=True, text=True, timeout=3000)
    assert out.returncode == 0, out.stderr[-3000:]
    assert json.loads(out.stdout)["groups"] == ["mc", "lincov"]
    assert out.stderr.count("compiling the numba kernels for this code version") == 1
    again = subprocess.run([sys.executable, "-m", "lunarnav", "compile", "--json"],
                           cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)
    assert json.loads(again.stdout) == {"compile_s": 0.0, "groups": []}
    assert "compiling" not in again.stderr
    probe = subprocess.run([sys.executable, "-c", AFTER_COMPILE], cwd=tmp_path, env=env,
                           capture_output=True, text=True, timeout=600)
    assert probe.returncode == 0, probe.stderr[-3000:]
    assert json.loads(probe.stdout.strip().splitlines()[-1]) == {"ok": True, "compiled": 0}


def test_a_kernel_numba_cannot_cache_gets_numba_s_warning_not_a_crash():
    """numba names the source file of a function it cannot cache (dynamic globals, lifted
    loops, as at NUMBA_OPT=0): the project's cache locator must know it."""
    from types import SimpleNamespace

    from numba.core import caching
    from numba.core.errors import NumbaWarning

    from lunarnav.models import gravity

    provenance.configure_numba_cache()
    impl = caching.CompileResultCacheImpl(gravity.gravity_accel.py_func)
    assert isinstance(impl._locator, kernel_cache.ProjectCacheLocator)
    cres = SimpleNamespace(lifted=(), library=SimpleNamespace(has_dynamic_globals=True),
                           fndesc=SimpleNamespace(qualname="gravity_accel"))
    with pytest.warns(NumbaWarning, match="Cannot cache compiled function"):
        assert impl.check_cachable(cres) is False
