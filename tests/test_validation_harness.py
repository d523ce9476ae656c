"""Validation harness end to end: seeded Monte Carlo against LinCov on short segments.

Bounds come from the sample size (docs/validation.md): the equality band of the sigma ratio at
a Bonferroni-corrected level over the compared items, so that the family of checks has a
5 % false-alarm rate; the seeds are fixed, so each test is deterministic.
"""

import json

import numpy as np
import pytest

from lunarnav_cli.main import main
from lunarnav.scenario import load_scenario
from validation.compare import CHECKPOINTS, HEADLINE
from validation.executors import LocalProcessExecutor
from validation.harness import validate
from validation.statistics import equality_band

HEAD = [n for g in HEADLINE.values() for n in g]


@pytest.fixture(scope="module")
def executor():
    with LocalProcessExecutor(2, preload=("truth_sim.simulator", "validation.campaign")) as ex:
        yield ex


def _checkpoint_ratios(comp):
    t = comp.table
    out = {}
    for cp in CHECKPOINTS:
        tc = comp.checkpoints[cp].time
        rows = t[np.isclose(t["time"], tc)]
        out[cp] = dict(zip(rows["output"], rows["ratio"]))
    return out


def _assert_equal_within_band(comp, n_runs):
    lo, hi = equality_band(n_runs, alpha=0.05 / (len(HEAD) * len(CHECKPOINTS)), about_zero=True)
    bad = []
    for cp, ratios in _checkpoint_ratios(comp).items():
        for name in HEAD:
            if not lo <= ratios[name] <= hi:
                bad.append(f"{cp}:{name}={ratios[name]:.3f}")
    assert not bad, f"outside the equality band [{lo:.3f}, {hi:.3f}]: {bad}"


@pytest.fixture(scope="module")
def ci_dir(tmp_path_factory):
    """The folder of the CI-sized comparison: its campaign (300 runs, seed 11, 600 s) is
    reused by the next test, which only changes LinCov."""
    return tmp_path_factory.mktemp("ci300")


@pytest.mark.slow  # 300 runs (about 20 s); CI's slow stage runs it
def test_ci_sized_comparison_agrees(ci_dir, executor):
    """300 seeded runs over the deorbit burn and 600 s of coast."""
    sc = load_scenario("high")
    comp, summary, paths = validate(sc, ci_dir, 300, 11, executor=executor, t_end=600.0,
                                   progress=False)
    assert summary["runs"] == 300 and summary["runs_failed"] == 0
    assert summary["verdict"] != "disagree"
    assert summary["failures"] == 0 and summary["power"]["detects_ratio_above"] > 1.1
    assert summary["tails"] and {r["checkpoint"] for r in summary["tails"]} == {
        "pdi", "braking_end", "landing"}
    _assert_equal_within_band(comp, 300)
    for f in ("report.md", "report.html", "comparisons.csv"):
        assert (ci_dir / f).stat().st_size > 0
    html = (ci_dir / "report.html").read_text()
    assert "src=\"http" not in html and "11" in html  # self-contained, seed in provenance


@pytest.mark.slow  # reuses the 300-run campaign above; CI's slow stage
def test_harness_detects_a_modelling_error(ci_dir, executor):
    """LinCov told the initial errors are 30 % larger than the Monte Carlo flies: the
    harness must see the mismatch (on the campaign of the CI-sized comparison, reused when
    that test ran first)."""
    sc = load_scenario("high")
    comp, summary, _ = validate(sc, ci_dir, 300, 11, executor=executor, t_end=600.0,
                                progress=False, _lincov_scenario=sc.with_overrides(
                                    {"sources.initial_state.scale": 1.3}))
    assert summary["verdict"] == "disagree" and summary["failures"] > 0


def test_validate_cli_refuses_bad_input(tmp_path, capsys):
    assert main(["validate", "--scenario", "high", "--runs", "1", "--out", str(tmp_path)]) == 2
    assert "--runs" in capsys.readouterr().err
    assert main(["validate", "--scenario", "high", "--runs", "50", "--sources", "gravty",
                 "--out", str(tmp_path)]) == 2
    assert "unknown source" in capsys.readouterr().err


@pytest.mark.slow
@pytest.mark.parametrize("name", ["high", "low"])
def test_full_validation_1000_runs(tmp_path, name):
    rc = main(["validate", "--scenario", name, "--runs", "1000", "--seed", "1",
               "--out", str(tmp_path), "--no-progress", "--json"])
    assert rc == 0
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["verdict"] in ("agree", "inconclusive", "disagree")
