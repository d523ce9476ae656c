"""A campaign folder holds data, never code: what it reads back is plain data checked
against the sha256 its manifest records before it is parsed."""

import json
import os
import shutil

import pytest

from lunarnav_cli.main import main
from validation import campaign as cp
from validation import campaign_run

T_END = 5.0


def _mc(out, runs, scenario="high", seed=3):
    return main(["mc", "--scenario", scenario, "--runs", str(runs), "--seed", str(seed),
                 "--out", str(out), "--t-end", str(T_END), "--workers", "1", "--no-progress"])


@pytest.fixture(scope="module")
def stored(tmp_path_factory):
    """A 3-run campaign folder (copied by each test before it plants anything)."""
    out = tmp_path_factory.mktemp("stored") / "mc"
    assert _mc(out, 3) == 0
    return out


def _copy(stored, tmp_path):
    out = tmp_path / "mc"
    shutil.copytree(stored, out)
    return out


def test_the_folder_holds_no_pickle(stored):
    man = cp.read_manifest(stored)
    assert man["format_version"] == cp.FORMAT_VERSION
    assert set(man["files"]) == set(cp.SETUP_FILES)
    assert not (stored / cp.LEGACY_NOMINAL_FILE).exists()
    nominal = cp.load_setup_files(str(stored), man["files"], man["scenario_hash"])[1]
    assert nominal.events["landing"] > nominal.events["pdi"]


@pytest.mark.parametrize("name", [cp.NOMINAL_FILE, cp.SCENARIO_FILE])
def test_a_pickle_planted_as_a_setup_file_is_refused_unexecuted(name, stored, tmp_path, capsys,
                                                                  malicious_pickle):
    out = _copy(stored, tmp_path)
    marker = tmp_path / "MARKER"
    (out / name).write_bytes(malicious_pickle(marker))
    capsys.readouterr()
    assert _mc(out, 4) == 2
    err = capsys.readouterr().err
    assert os.path.join(str(out), name) in err and "sha256" in err and "Traceback" not in err
    assert not marker.exists()
    assert not (out / cp.RUNS_DIR / "run_000003.json").exists()  # nothing flown


def test_a_worker_checks_the_setup_files_itself(stored, tmp_path, malicious_pickle):
    """The task a worker runs checks the files against the sha256 it carries (a folder
    changed after the command checked it, a Dask worker's staged copy)."""
    out = _copy(stored, tmp_path)
    man = cp.read_manifest(out)
    marker = tmp_path / "MARKER"
    (out / cp.NOMINAL_FILE).write_bytes(malicious_pickle(marker))
    campaign_run._SETUPS.clear()
    task = cp.RunTask(str(out), man["scenario_hash"], 3, T_END, files=man["files"])
    with pytest.raises(cp.CampaignError, match=cp.NOMINAL_FILE):
        task(3)
    assert not marker.exists()


@pytest.mark.parametrize("which", ["parquet", "record"])
def test_a_pickle_planted_as_a_run_file_is_rejected_unexecuted(which, stored, tmp_path, capsys,
                                                                 malicious_pickle):
    out = _copy(stored, tmp_path)
    marker = tmp_path / "MARKER"
    pq_path, js_path = cp.run_paths(str(out), 1)
    path = pq_path if which == "parquet" else js_path
    with open(path, "wb") as fh:
        fh.write(malicious_pickle(marker))
    capsys.readouterr()
    assert _mc(out, 3) == 0
    err = capsys.readouterr().err
    assert "stored run 1 rejected" in err and os.path.basename(path) in err
    assert not marker.exists()
    summary = json.loads((out / cp.SUMMARY).read_text())
    assert [r["index"] for r in summary["runs_rejected"]] == [1]


@pytest.mark.parametrize("name", [cp.NOMINAL_FILE, cp.SCENARIO_FILE])
def test_a_valid_file_of_another_campaign_is_refused(name, stored, tmp_path, capsys):
    other = tmp_path / "other"
    assert _mc(other, 1, scenario="low", seed=3) == 0
    out = _copy(stored, tmp_path)
    shutil.copy(other / name, out / name)
    capsys.readouterr()
    assert _mc(out, 4) == 2
    err = capsys.readouterr().err
    assert os.path.join(str(out), name) in err and "sha256" in err


def test_an_old_folder_with_a_pickled_nominal_is_refused_unread(stored, tmp_path, capsys,
                                                                 malicious_pickle):
    """A folder written before format version 2 (a pickled nominal, no checksums) is
    refused with what to do, its pickle never read; --force flies it again."""
    out = _copy(stored, tmp_path)
    marker = tmp_path / "MARKER"
    man = cp.read_manifest(out)
    del man["format_version"], man["files"]
    (out / cp.MANIFEST).write_text(json.dumps(man))
    (out / cp.NOMINAL_FILE).unlink()
    (out / cp.LEGACY_NOMINAL_FILE).write_bytes(malicious_pickle(marker))
    capsys.readouterr()
    assert _mc(out, 3) == 2
    err = capsys.readouterr().err
    assert "format version 1" in err and cp.LEGACY_NOMINAL_FILE in err and "--force" in err
    assert not marker.exists()
    assert main(["mc", "--scenario", "high", "--runs", "3", "--seed", "3", "--out", str(out),
                 "--t-end", str(T_END), "--workers", "1", "--no-progress", "--force"]) == 0
    assert not marker.exists() and not (out / cp.LEGACY_NOMINAL_FILE).exists()
    assert cp.read_manifest(out)["format_version"] == cp.FORMAT_VERSION


def test_a_damaged_manifest_is_named(stored, tmp_path, capsys):
    out = _copy(stored, tmp_path)
    text = (out / cp.MANIFEST).read_text()
    (out / cp.MANIFEST).write_text(text[: len(text) // 2])
    capsys.readouterr()
    assert _mc(out, 3) == 2
    err = capsys.readouterr().err
    assert os.path.join(str(out), cp.MANIFEST) in err and "--force" in err
    assert "Traceback" not in err


def test_cache_folders_are_private(tmp_path, monkeypatch):
    """The numba cache and the nominal cache are created mode 0700 (each missing level)
    whatever the umask; a numba cache folder others may write to is not used."""
    import stat

    from lunarnav import provenance
    from lunarnav.scenario import load_scenario
    from trajectory import design

    def mode(p):
        return stat.S_IMODE(os.stat(p).st_mode)

    old = os.umask(0)
    try:
        numba_dir = tmp_path / "numba" / "root" / "ident"
        provenance.mark_used(str(numba_dir))
        for p in (numba_dir, numba_dir.parent, numba_dir.parent.parent):
            assert mode(p) == 0o700, p
        nominal_dir = tmp_path / "nominal" / "cache"
        monkeypatch.setenv("LUNARNAV_CACHE_DIR", str(nominal_dir))
        design._build_cached.cache_clear()
        design.build_nominal(load_scenario("high"))
        assert mode(nominal_dir) == mode(nominal_dir.parent) == 0o700
        assert len(list(nominal_dir.glob("nominal-*.npz"))) == 1
        shared = tmp_path / "shared"
        shared.mkdir(mode=0o777)
        with pytest.raises(PermissionError, match="writable by others"):
            provenance.mark_used(str(shared))
    finally:
        os.umask(old)
        design._build_cached.cache_clear()


def _session_processes(sid):
    """PIDs of the live (not zombie) processes of session ``sid`` (Linux /proc)."""
    out = []
    for name in os.listdir("/proc"):
        if not name.isdigit():
            continue
        try:
            with open(f"/proc/{name}/stat") as fh:
                fields = fh.read().rpartition(")")[2].split()
        except OSError:
            continue
        if fields[0] != "Z" and int(fields[3]) == sid:
            out.append(int(name))
    return out


@pytest.mark.skipif(not os.path.isdir("/proc"), reason="needs /proc to list processes")
def test_a_killed_campaign_leaves_no_process_behind(tmp_path):
    """SIGKILL the command of a 2-worker campaign (as an out-of-memory killer or a batch
    scheduler's time limit would): within 10 s none of its processes (fork server,
    workers, resource tracker) remains; the resume is bit-identical."""
    import signal
    import subprocess
    import sys
    import time

    import pandas as pd

    from validation.executors import SerialExecutor
    from lunarnav.scenario import load_scenario

    n_runs, t_end = 16, 200.0
    ref = str(tmp_path / "ref")
    cp.run_campaign(load_scenario("high"), ref, 3, runs=n_runs, executor=SerialExecutor(),
                    t_end=t_end, progress=False)
    out = str(tmp_path / "killed")
    cmd = [sys.executable, "-m", "lunarnav_cli.main", "mc", "--scenario", "high", "--runs",
           str(n_runs), "--seed", "3", "--out", out, "--t-end", str(t_end), "--workers", "2",
           "--no-progress"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    runs_dir = os.path.join(out, cp.RUNS_DIR)
    try:
        deadline = time.time() + 300
        while time.time() < deadline and proc.poll() is None:
            if os.path.isdir(runs_dir) and len(os.listdir(runs_dir)) >= 2:
                break
            time.sleep(0.02)
        assert proc.poll() is None, "campaign finished before it could be killed"
        assert len(_session_processes(proc.pid)) >= 4  # command, server, 2 workers
        os.kill(proc.pid, signal.SIGKILL)  # the command alone, not its process group
        proc.wait()
        t_kill = time.time()
        while _session_processes(proc.pid) and time.time() - t_kill < 10.0:
            time.sleep(0.1)
        assert _session_processes(proc.pid) == []
    finally:
        for pid in _session_processes(proc.pid):
            os.kill(pid, signal.SIGKILL)
    assert len(os.listdir(runs_dir)) < n_runs
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr
    pd.testing.assert_frame_equal(cp.load_results(out), cp.load_results(ref), check_exact=True)
