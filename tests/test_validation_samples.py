"""The comparison read from a campaign in pieces equals the comparison of the whole arrays.

The harness reads a campaign column by column into scratch files and hands the statistics
one block of output times at a time; this must give the same table (every column of
comparisons.csv), NEES series and per-run NEES, bit for bit, as building the (N, T) arrays
in memory.
"""

import os
import shutil
import subprocess
import sys
import time

import numpy as np
import pandas as pd
import pytest

from lunarnav.scenario import load_scenario
from validation import campaign as cp
from validation import samples
from validation.compare import build_comparison
from validation.executors import SerialExecutor
from validation.harness import OUTPUTS, PV_COLUMNS

T_END = 40.0


@pytest.fixture(scope="module")
def campaign(tmp_path_factory):
    out = str(tmp_path_factory.mktemp("mc"))
    cp.run_campaign(load_scenario("high"), out, 5, runs=12, executor=SerialExecutor(),
                    t_end=T_END, progress=False)
    return out


def _in_memory(out, times):
    """The (N, T) arrays built from the whole results frame (the reference)."""
    df = cp.load_results(out).sort_values(["run", "t"])
    df = df[np.isin(np.round(df["t"].to_numpy(), 6), np.round(times, 6))]
    n = df["run"].nunique()
    mc = {name: df[col].to_numpy().reshape(n, times.size) for name, (col, _) in OUTPUTS.items()}
    pv = np.stack([df[c].to_numpy().reshape(n, times.size) for c in PV_COLUMNS], axis=2)
    return mc, pv


@pytest.mark.parametrize("block, bootstrap", [(7, 0), (256, 0), (5, 200)])
def test_blockwise_comparison_equals_in_memory(campaign, monkeypatch, block, bootstrap):
    times = np.unique(cp.load_results(campaign, columns=["t"])["t"].to_numpy())[::3]
    mc, pv = _in_memory(campaign, times)
    rng_sig = np.random.default_rng(3)
    lc = {k: np.abs(v.std(axis=0)) * rng_sig.uniform(0.8, 1.2, times.size) + 1e-9
          for k, v in mc.items()}
    P = np.einsum("ntk,ntl->tkl", pv, pv) / pv.shape[0] + 1e-6 * np.eye(6)
    checkpoints = {"pdi": times[-1] / 3, "braking_end": 2 * times[-1] / 3, "landing": times[-1]}
    opts = dict(about_zero=True, kurtosis_threshold=0.0 if bootstrap else 1.0,
                bootstrap=bootstrap)

    def compare(source, pv_errors):
        rng = np.random.default_rng(11) if bootstrap else None
        return build_comparison(source, lc, times, checkpoints, pv_errors=pv_errors, pv_cov=P,
                                rng=rng, **opts)

    monkeypatch.setattr(samples, "BLOCK", 10**6)  # reference: one block, whole arrays
    ref = compare(mc, pv)
    monkeypatch.setattr(samples, "BLOCK", block)
    columns = {name: col for name, (col, _) in OUTPUTS.items()}
    columns.update({c: c for c in PV_COLUMNS})
    with samples.CampaignSamples(campaign, columns, times) as source:
        assert source.shape == (12, times.size) and source.dropped.size == 0
        np.testing.assert_array_equal(source.runs, np.arange(12))
        got = compare(source, PV_COLUMNS)
        np.testing.assert_array_equal(source.rows("nav_pos_altitude", [2, 5]),
                                      mc["nav_pos_altitude"][[2, 5]])
        scratch = source._dir
    assert not __import__("os").path.exists(scratch)  # scratch files removed
    if bootstrap:
        assert (ref.table["method"] == "bootstrap").any()
    pd.testing.assert_frame_equal(got.table, ref.table, check_exact=True)
    pd.testing.assert_frame_equal(got.nees, ref.nees, check_exact=True)
    np.testing.assert_array_equal(got.run_nees, ref.run_nees)
    assert got.verdict == ref.verdict and got.reasons == ref.reasons
    # and the chunked result is exactly reproducible
    with samples.CampaignSamples(campaign, columns, times) as source:
        again = compare(source, PV_COLUMNS)
    pd.testing.assert_frame_equal(again.table, got.table, check_exact=True)


def test_missing_output_time_drops_the_run(campaign):
    """A run whose file lacks some of the compared times is left out, by index."""
    times = np.unique(cp.load_results(campaign, columns=["t"])["t"].to_numpy())
    with samples.CampaignSamples(campaign, ["err_dr"], np.append(times, times[-1] + 0.5)) as s:
        assert s.shape[0] == 0 and s.dropped.tolist() == list(range(12))


def test_a_block_is_read_from_its_own_bytes_only(campaign, monkeypatch):
    """Each block of output times is stored contiguously and read alone: spoiling every
    other block's bytes in the scratch file leaves the block read unchanged (what bounds
    the comparison's memory by one block, whatever N), and a small write buffer (a flush
    every few runs) stores the same values."""
    times = np.unique(cp.load_results(campaign, columns=["t"])["t"].to_numpy())
    monkeypatch.setattr(samples, "BLOCK", 8)
    monkeypatch.setattr(samples.CampaignSamples, "BUFFER_BYTES", 5 * 8 * 8 * -(-times.size // 8))
    ref, _ = _in_memory(campaign, times)
    with samples.CampaignSamples(campaign, ["err_alt"], times) as source:
        np.testing.assert_array_equal(source.block("err_alt", 0, times.size),
                                      ref["nav_pos_altitude"])
        np.testing.assert_array_equal(source.block("err_alt", 5, 19),
                                      ref["nav_pos_altitude"][:, 5:19])
        first = source.block("err_alt", 8, 16)
        path = source._path("err_alt")
        data = np.fromfile(path)
        n = source.shape[0]
        spoiled = np.full_like(data, np.nan)
        spoiled[8 * n:16 * n] = data[8 * n:16 * n]  # block 1 (times 8..15) kept
        spoiled.tofile(path)
        np.testing.assert_array_equal(source.block("err_alt", 8, 16), first)
        assert np.isnan(source.block("err_alt", 0, 8)).all()


def test_blocks_narrow_as_the_runs_grow():
    """One column's block stays within BLOCK_BYTES whatever N (at least 8 times)."""
    assert samples.block_size(1000) == 256 and samples.block_size(12) == 256
    assert samples.block_size(10_000) == 52
    assert samples.block_size(10**7) == 8
    for n in (1, 999, 5000, 10_000, 123_457):
        b = samples.block_size(n)
        assert 8 <= b <= samples.BLOCK and (b == 8 or n * b * 8 <= samples.BLOCK_BYTES)
    assert samples.ArraySamples({"x": np.zeros((10_000, 3))}).block_size == 52


def test_a_killed_comparisons_scratch_is_removed_by_the_next(campaign):
    """A comparison killed midway leaves its scratch folder (gigabytes at 10,000 runs) in
    the campaign folder; the next comparison of that campaign removes it, and keeps a
    live comparison's."""
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    made = {}
    for name, pid, age in (("dead", dead.pid, 0.0), ("live", os.getppid(), 0.0),
                           ("anon_old", None, 3600.0), ("anon_new", None, 0.0)):
        path = os.path.join(campaign, samples.SCRATCH_PREFIX + name)
        os.makedirs(path)
        with open(os.path.join(path, "x.f8"), "wb") as fh:
            fh.write(b"\0" * 64)
        if pid is not None:
            with open(os.path.join(path, samples.OWNER_FILE), "w") as fh:
                fh.write(str(pid))
        if age:
            os.utime(path, (time.time() - age,) * 2)
        made[name] = path
    times = np.unique(cp.load_results(campaign, columns=["t"])["t"].to_numpy())
    with samples.CampaignSamples(campaign, ["err_dr"], times) as s:
        own = s._dir
        assert os.path.isdir(own)
        left = {n for n, p in made.items() if os.path.isdir(p)}
    assert left == {"live", "anon_new"}
    assert not os.path.exists(own)
    for n in left:
        shutil.rmtree(made[n])
