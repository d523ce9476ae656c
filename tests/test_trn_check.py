"""Monte Carlo check of one TRN requirement cell (validation.trn_check)."""

import json

import numpy as np
import pandas as pd
import pytest

from lunarnav_cli.main import main
from validation.trn_check import REL_OUTPUTS, RESULT_FILE, verdict_of


@pytest.mark.slow  # in CI's slow stage (.ci/run)
def test_check_cell_compares_the_landing_relative_error(tmp_path, capsys):
    """A small check of a position-TRN cell at a given accuracy, through the command line:
    the Monte Carlo 3-sigma is the root-sum-square of the sigmas about zero at landing
    (recomputed from the campaign), the harness's LinCov equals the study's continuation, and
    30 runs cannot confirm 10 % (inconclusive: exit code 0 with a warning)."""
    rc = main(["study", "trn-check", "--trajectory", "high", "--type", "position", "--region",
               "I", "--schedule", "10s", "--sigma", "20", "--runs", "30", "--seed", "4",
               "--workers", "2", "--no-progress", "--json", "--out", str(tmp_path)])
    out, err = capsys.readouterr()
    assert rc == 0 and "warning: verdict inconclusive" in err
    res = json.loads(out)
    assert res["sigma"] == 20.0 and res["runs"] == 30 and res["runs_failed"] == 0
    assert res["lincov_3sigma_harness_m"] == pytest.approx(res["lincov_3sigma_m"], rel=1e-6)
    df = pd.read_parquet(tmp_path / "mc" / "results")
    land = df[df["t"] == df["t"].max()]
    cols = ["err_rel_dr", "err_rel_cr", "err_rel_alt"]
    mc3 = 3.0 * np.sqrt(sum(np.mean(land[c] ** 2) for c in cols))
    assert res["mc_3sigma_m"] == pytest.approx(mc3, rel=1e-9)
    lo, hi = res["mc_3sigma_bounds_m"]
    assert lo < res["mc_3sigma_m"] < hi
    assert list(res["components"]) == list(REL_OUTPUTS)
    assert res["verdict"] == "inconclusive"  # below the runs needed to show 10 %
    from validation.statistics import runs_to_resolve

    open_ratios = [c["ratio"] for c in res["components"].values()
                   if not (c["equivalent"] or c["outside"])]
    assert res["runs_to_resolve"] == max(runs_to_resolve(r, about_zero=True) for r in open_ratios)
    assert res["runs_to_resolve"] > 30
    assert json.loads((tmp_path / RESULT_FILE).read_text()) == res


def test_verdicts():
    def rows(ratios, equivalent, outside):
        return pd.DataFrame({"ratio": ratios, "equivalent": equivalent, "outside": outside})

    assert verdict_of(rows([1.0, 1.02, 0.97], [True] * 3, [False] * 3)) == "confirmed"
    assert verdict_of(rows([3.5, 1.8, 1.0], [False, False, True],
                           [True, True, False])) == "lincov optimistic"
    assert verdict_of(rows([0.8, 1.0, 1.0], [False, True, True],
                           [True, False, False])) == "lincov conservative"
    assert verdict_of(rows([1.05, 1.0, 1.0], [False, True, True], [False] * 3)) == "inconclusive"


@pytest.mark.parametrize("argv, needle", [
    (["--region", "IX"], "region"),
    (["--sigma", "-1"], "sigma"),
    (["--runs", "1"], "--runs"),
    (["--trajectory", "nowhere.toml"], "--trajectory"),
])
def test_cli_refuses_bad_input_before_work(argv, needle, tmp_path, capsys):
    base = {"--trajectory": "high", "--type": "angles", "--region": "I", "--schedule": "10s",
            "--out": str(tmp_path / "c")}
    for k, v in zip(argv[::2], argv[1::2]):
        base[k] = v
    args = ["study", "trn-check"] + [x for kv in base.items() for x in kv]
    assert main(args) == 2
    assert needle in capsys.readouterr().err
    assert not (tmp_path / "c").exists()
