"""Faults of the environment (no space left, a read-only or forbidden folder) are named
with the path and what was kept, exit code 5, no traceback; a campaign that cannot fit
is refused before any work, at once whatever --runs."""

import errno
import os
import subprocess
import sys
import time

import pytest

from lunarnav_cli._common import EXIT_ENVIRONMENT
from lunarnav_cli.main import main
from validation import campaign as cp
from validation import campaign_folder, campaign_run
from validation.executors import SerialExecutor

T_END = 5.0


@pytest.fixture
def serial(monkeypatch):
    """The command line's campaigns fly in this process (the injected faults reach them)."""
    import validation.dask_executor as dx

    monkeypatch.setattr(dx, "executor_from_options", lambda args, n: SerialExecutor())


def _no_space_after(monkeypatch, module, name, calls):
    """``module.name`` raises ENOSPC (naming the file) from its call number ``calls + 1``."""
    real = getattr(module, name)
    count = {"n": 0}

    def writer(*args, **kw):
        count["n"] += 1
        if count["n"] > calls:
            path = args[1] if len(args) > 1 else args[0]
            raise OSError(errno.ENOSPC, "No space left on device", str(path))
        return real(*args, **kw)

    monkeypatch.setattr(module, name, writer)


def test_mc_on_a_full_disk_names_the_path_and_the_runs_kept(tmp_path, monkeypatch, capsys,
                                                           serial):
    out = tmp_path / "mc"
    argv = ["mc", "--scenario", "high", "--runs", "6", "--seed", "3", "--out", str(out),
            "--t-end", str(T_END), "--no-progress"]
    _no_space_after(monkeypatch, campaign_run, "_write_parquet_atomic", 2)
    capsys.readouterr()
    assert main(argv) == EXIT_ENVIRONMENT
    err = capsys.readouterr().err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    assert "no space left on device" in err and "run_000002.parquet" in err
    assert f"2 of 6 runs are stored in {out}" in err and "free space" in err
    monkeypatch.undo()
    import validation.dask_executor as dx

    monkeypatch.setattr(dx, "executor_from_options", lambda args, n: SerialExecutor())
    assert main(argv + ["--json"]) == 0  # room made: the same command resumes
    assert '"runs_reused": 2' in capsys.readouterr().out


def test_a_forbidden_out_folder_is_named(tmp_path, monkeypatch, capsys, serial):
    out = tmp_path / "ro" / "mc"

    def refuse(path, *a, **kw):
        raise PermissionError(errno.EACCES, "Permission denied", str(path))

    monkeypatch.setattr(campaign_run.os, "makedirs", refuse)
    rc = main(["mc", "--scenario", "high", "--runs", "2", "--out", str(out), "--t-end",
               str(T_END), "--no-progress"])
    err = capsys.readouterr().err
    assert rc == EXIT_ENVIRONMENT and "Traceback" not in err
    assert f"permission denied: {out}" in err and "permissions" in err


@pytest.mark.slow  # a whole validation (about 9 s); CI's slow stage runs it
def test_validate_on_a_full_disk_keeps_the_campaign(tmp_path, monkeypatch, capsys, serial):
    """The report cannot be written: the campaign in OUT/mc is named as kept; after room
    is made, the same command reuses it."""
    from validation import report

    out = tmp_path / "v"
    argv = ["validate", "--scenario", "high", "--runs", "10", "--seed", "2", "--out", str(out),
            "--t-end", "30", "--no-progress", "--no-fail"]
    real = report._atomic_write

    def full(path, data):
        if str(path).endswith("report.html"):
            raise OSError(errno.ENOSPC, "No space left on device", str(path))
        return real(path, data)

    monkeypatch.setattr(report, "_atomic_write", full)
    capsys.readouterr()
    assert main(argv) == EXIT_ENVIRONMENT
    err = capsys.readouterr().err
    assert "Traceback" not in err and "report.html" in err
    assert f"10 of 10 runs are stored in {out / 'mc'}" in err


def test_a_campaign_that_cannot_fit_is_refused_before_any_work(tmp_path, monkeypatch, capsys,
                                                               serial):
    monkeypatch.setattr(campaign_folder, "_free_bytes", lambda path: 50e6)
    rc = main(["mc", "--scenario", "high", "--runs", "400", "--out", str(tmp_path / "mc"),
               "--no-progress"])
    err = capsys.readouterr().err
    assert rc == EXIT_ENVIRONMENT and "Traceback" not in err
    assert "needs about" in err and "50 MB free" in err and "--output-step" in err
    assert not (tmp_path / "mc" / cp.RUNS_DIR).exists()


def test_a_billion_runs_are_refused_by_the_disk_check_at_once(tmp_path):
    """An extra zero: --runs 1000000000 is refused by the disk check, not by the kernel's
    out-of-memory killer (planning a campaign does not grow with --runs)."""
    out = tmp_path / "mc"
    cmd = [sys.executable, "-m", "lunarnav_cli.main", "mc", "--scenario", "high", "--runs",
           "1000000000", "--seed", "3", "--out", str(out), "--no-progress"]
    t0 = time.perf_counter()
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert res.returncode == EXIT_ENVIRONMENT, res.stderr
    assert "1000000000 runs" in res.stderr and "free" in res.stderr
    assert "Traceback" not in res.stderr
    assert not out.exists()
    print(f"refused in {time.perf_counter() - t0:.2f} s (process start included)")


def test_planning_is_lazy():
    """The runs still to fly are produced as asked for."""
    todo = campaign_run._Todo(range(10**12), {0, 2})
    assert len(todo) == 10**12 - 2
    it = iter(todo)
    assert [next(it) for _ in range(3)] == [1, 3, 4]
    moments = cp.EnsembleMoments(range(10**12))
    assert moments._order == range(10**12)
    assert os.environ.get("LUNARNAV_COMMAND_PID") is None
