"""Sweeps: rows equal direct LinCov runs of the same overridden scenarios; the command line
writes its files; bad input is refused, naming the key, before any run. The process pool
(lincov.parallel): input order, errors named, workers=1 in this process."""

import json
import multiprocessing
import os
import signal
import time

import numpy as np
import pandas as pd
import pytest

from lincov import parallel, studies
from lincov.engine import run_lincov
from lunarnav.scenario import ScenarioError, load_scenario
from lunarnav_cli.main import main
from trajectory.design import build_nominal

KEY = "sensors.altimeter.max_altitude_km"
# two combinations: two altimeter ceilings with the LOW initial-error set (a second key, a
# string value, varied over one value)
VARY = {KEY: [2, 20], "initial_error.set": ["low"]}
METRICS = [m[0] for m in studies.SWEEP_METRICS]


@pytest.fixture(scope="module")
def high():
    return load_scenario("high")


@pytest.fixture(scope="module")
def swept(high):
    return studies.sweep(high, VARY, workers=2)


def test_sweep_rows_equal_direct_runs(high, swept):
    assert list(swept.columns) == [KEY, "initial_error.set"] + METRICS
    assert METRICS == ["nav_pos_3sigma_pdi_m", "nav_pos_3sigma_braking_end_m",
                       "nav_pos_3sigma_landing_m", "nav_vel_3sigma_pdi_mps",
                       "nav_vel_3sigma_braking_end_mps", "nav_vel_3sigma_landing_mps",
                       "rel_pos_3sigma_landing_m"]
    assert swept[KEY].tolist() == [2, 20] and swept["initial_error.set"].tolist() == ["low"] * 2
    for k, alt in enumerate((2, 20)):
        sc = high.with_overrides({KEY: alt, "initial_error.set": "low"})
        res = run_lincov(sc, nominal=build_nominal(sc))
        want = {}
        for block, prefix, unit in (("r", "nav_pos", "m"), ("v", "nav_vel", "mps")):
            for cp, v in res.event_values("nav_error", block).items():
                want[f"{prefix}_3sigma_{cp}_{unit}"] = v
        want["rel_pos_3sigma_landing_m"] = res.event_values("nav_error", "rel")["landing"]
        for col in METRICS:
            assert swept.loc[k, col] == pytest.approx(want[col], rel=1e-12, abs=0), col
    # the lower altimeter ceiling leaves the landing error larger (fewer altimeter updates)
    assert swept.loc[0, "nav_pos_3sigma_landing_m"] != swept.loc[1, "nav_pos_3sigma_landing_m"]


def test_sweep_cli_writes_the_files(tmp_path, swept, capsys):
    out = tmp_path / "sw"
    rc = main(["sweep", "--scenario", "high", "--vary", f"{KEY}=2,20",
               "--vary", "initial_error.set=low", "--out", str(out), "--json", "--workers", "2"])
    assert rc == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["varied"] == [KEY, "initial_error.set"] and doc["workers"] == 2
    assert pd.DataFrame(doc["rows"]).equals(swept)
    pq = pd.read_parquet(out / "sweep.parquet")
    assert pq.equals(swept)
    csv = pd.read_csv(out / "sweep.csv")
    assert list(csv.columns) == list(swept.columns)
    np.testing.assert_allclose(csv[METRICS].to_numpy(), swept[METRICS].to_numpy(), rtol=1e-9)
    for k in VARY:
        png = out / f"sweep_{k}.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("vary, needle", [
    ([f"{KEY}x=2,5"], f"{KEY}x: unknown key"),
    ([f"{KEY}=2,-5"], f"{KEY}: must be > 0, got -5"),
    ([f"{KEY}=2,five"], f"{KEY}: expected a number"),
    ([f"{KEY}="], f"--vary {KEY}: no values"),
    ([f"{KEY}=2,,5"], f"--vary {KEY}: empty value"),
    ([f"{KEY}=2,5,2.0"], f"{KEY}: value 2.0 given twice"),
    ([f"{KEY}=2", f"{KEY}=5"], f"--vary {KEY}: key varied twice"),
    ([KEY], "expected KEY=V1,V2"),
    (["=2,5"], "expected KEY=V1,V2"),
    ([f"{KEY}=[2,5"], f"--vary {KEY}: unbalanced brackets"),
    (["trn.region=III"], "trn.region: region 'III' selected"),
    ([], "--vary: give at least one"),
])
def test_sweep_refuses_bad_input_before_any_run(vary, needle, tmp_path, monkeypatch, capsys):
    def no_run(sc):
        raise AssertionError("a LinCov run started")

    monkeypatch.setattr(studies, "sweep_row", no_run)
    argv = ["sweep", "--scenario", "high", "--out", str(tmp_path / "o"), "--workers", "1"]
    for v in vary:
        argv += ["--vary", v]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert needle in err, err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert not (tmp_path / "o" / "sweep.csv").exists()


@pytest.mark.parametrize("variations, needle", [
    ({}, "no key to vary"), ({KEY: []}, f"{KEY}: no values"),
    ({KEY: [5, 5]}, f"{KEY}: value 5 given twice"),
    ({"sensors.altimeter.enabled": [True, 1]}, "sensors.altimeter.enabled: expected true or false"),
])
def test_sweep_api_refuses_bad_variations(high, variations, needle):
    with pytest.raises(ScenarioError, match=needle):
        studies.sweep_scenarios(high, variations)


def test_sweep_workers_option_checked(tmp_path, capsys):
    assert main(["sweep", "--scenario", "high", "--vary", f"{KEY}=2", "--workers", "0",
                 "--out", str(tmp_path)]) == 2
    assert "--workers must be >= 1" in capsys.readouterr().err


# ------------------------------------------------------------------ lincov.parallel
def _square_or_fail(x):
    if x == 3:
        raise ValueError(f"bad item {x}")
    return x * x, os.getpid()


def _square_and_pid(x):
    return x * x, os.getpid()


def test_map_ordered_keeps_the_order_and_uses_processes():
    out = parallel.map_ordered(_square_and_pid, range(7), workers=2)
    assert [v for v, _ in out] == [x * x for x in range(7)]
    assert os.getpid() not in {p for _, p in out}


def _worker_view(_):
    from lincov import loop

    return parallel.in_worker(), loop.overlap()


def test_workers_know_they_are_workers():
    """A study's workers keep the cores busy: in them a LinCov run computes no chunk ahead
    on another thread (lincov.loop.overlap() is 0); here it may."""
    assert not parallel.in_worker()
    assert parallel.map_ordered(_worker_view, [0, 1], workers=2) == [(True, 0), (True, 0)]
    assert not parallel.in_worker()


def test_map_ordered_one_worker_runs_here():
    out = parallel.map_ordered(_square_and_pid, [1, 2], workers=1)
    assert out == [(1, os.getpid()), (4, os.getpid())]


@pytest.mark.parametrize("workers", [1, 2])
def test_map_ordered_raises_the_task_error(workers):
    with pytest.raises(ValueError, match="bad item 3") as info:
        parallel.map_ordered(_square_or_fail, [1, 2, 3, 4], workers=workers)
    if workers > 1:
        assert any("task 3 of 4" in n for n in info.value.__notes__)


def test_resolve_workers():
    assert parallel.resolve_workers(None, 100) == parallel.default_workers()
    assert parallel.resolve_workers(8, 3) == 3
    with pytest.raises(ValueError, match="workers must be an integer >= 1"):
        parallel.resolve_workers(0, 3)


def _interrupt_the_caller(item):
    """A task that presses Ctrl-C on the caller, then would run for a minute."""
    caller, x = item
    if x == 0:
        os.kill(caller, signal.SIGINT)
    time.sleep(60)
    return x


def test_map_ordered_ctrl_c_stops_the_workers():
    # Ctrl-C as at a terminal: a process started in the background of a non-interactive
    # shell inherits SIGINT ignored, and Python then raises no KeyboardInterrupt
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        t0 = time.perf_counter()
        with pytest.raises(KeyboardInterrupt):
            parallel.map_ordered(_interrupt_the_caller, [(os.getpid(), x) for x in range(4)],
                                 workers=2)
    finally:
        signal.signal(signal.SIGINT, previous)
    assert time.perf_counter() - t0 < 30  # the sleeping workers were ended, not waited for
    assert not multiprocessing.active_children()
    assert not parallel._RUNNING
    # the pool is usable again afterwards
    assert parallel.map_ordered(abs, [-1, -2], workers=2) == [1, 2]
