"""The linear-limit check (``lunarnav verify --linear-limit``): every source at 1/100, the
Monte Carlo must be LinCov within the sampling noise, state by state and sensor by sensor.

The sensor items' rule (the median over updates of the innovation ratio, against one
ratio's band at half the level) is checked here on synthetic campaigns whose innovations
are correlated across updates as a filter's are; the bounds come from the number of
synthetic campaigns (binomial, 99 %).
"""

import numpy as np
import pytest
from scipy import stats

from lunarnav.scenario import load_scenario
from lunarnav_cli.main import main
from validation.executors import LocalProcessExecutor
from validation.linear_limit import check_linear_limit, linear_limit, linear_limit_scenario
from validation.statistics import equality_band


def _median_ratios(rng, campaigns, runs, updates, rho, sigma):
    """Median over ``updates`` of the innovation ratio sqrt(mean nu^2) of each synthetic
    campaign; the innovations are AR(1) across updates (correlation ``rho`` between
    neighbours) with true sigma ``sigma`` against a predicted sigma of 1."""
    nu = np.empty((campaigns, runs, updates))
    nu[..., 0] = rng.standard_normal((campaigns, runs))
    c = np.sqrt(1.0 - rho * rho)
    for u in range(1, updates):
        nu[..., u] = rho * nu[..., u - 1] + c * rng.standard_normal((campaigns, runs))
    ratio = sigma * np.sqrt(np.mean(nu * nu, axis=1))
    return np.median(ratio, axis=1)


@pytest.mark.parametrize("rho", [0.0, 0.9, 0.999])
def test_the_median_rule_keeps_its_false_alarm_rate_whatever_the_correlation(rho):
    alpha, runs, campaigns = 0.05, 200, 2000
    rng = np.random.default_rng(20261224)
    lo, hi = equality_band(runs, alpha=alpha / 2, about_zero=True)
    med = _median_ratios(rng, campaigns, runs, 60, rho, 1.0)
    alarms = int(np.count_nonzero((med < lo) | (med > hi)))
    assert alarms <= stats.binom.ppf(0.99, campaigns, alpha), alarms


def test_the_median_rule_sees_a_wrong_innovation_covariance():
    """A 20 % error of the predicted innovation sigma (the size a wrong partial makes at the
    least) is seen in nearly every 300-run campaign (the default), correlated updates and
    all, at the level of a family of 60 items."""
    runs, campaigns = 300, 400
    rng = np.random.default_rng(7)
    lo, hi = equality_band(runs, alpha=0.05 / (2 * 60), about_zero=True)
    for sigma in (1.2, 0.8):
        med = _median_ratios(rng, campaigns, runs, 60, 0.9, sigma)
        seen = np.count_nonzero((med < lo) | (med > hi))
        assert seen >= stats.binom.ppf(0.01, campaigns, 0.95), (sigma, seen)


def test_the_scale_is_checked():
    with pytest.raises(ValueError, match="scale"):
        linear_limit_scenario(load_scenario("high"), 0.5)
    sc = linear_limit_scenario(load_scenario("high"), 0.01)
    assert sc.sources.gravity.scale == pytest.approx(0.01)


def test_verify_refuses_too_few_linear_limit_runs(capsys):
    assert main(["verify", "--scenario", "high", "--linear-limit", "--runs", "10"]) == 2
    assert "--runs" in capsys.readouterr().err


@pytest.fixture(scope="module")
def limit_dir(tmp_path_factory):
    """The folder of the linear-limit campaign (reused by the mistuned-LinCov test)."""
    return tmp_path_factory.mktemp("linear-limit")


@pytest.fixture(scope="module")
def executor():
    with LocalProcessExecutor(2, preload=("truth_sim.preload", "validation.campaign")) as ex:
        yield ex


@pytest.mark.slow  # 300 full flights (about 2 min); CI's slow stage
def test_linear_limit_every_source_scaled_down(limit_dir, executor):
    """Deorbit to landing with every source at 1/100: every compared output at every
    checkpoint and every sensor's innovations inside the strict bands."""
    lin = linear_limit(load_scenario("high"), limit_dir, runs=300, seed=5, executor=executor)
    assert lin.summary["runs_failed"] == 0 and lin.runs == 300
    t = lin.table
    assert set(t[t["kind"] == "sensor"]["item"]) == {
        "star_camera", "altimeter", "velocimeter", "trn_position", "trn_angles"}
    assert lin.ok, lin.failures()


@pytest.mark.slow  # reuses the campaign above
def test_linear_limit_names_a_mistuned_sensor(limit_dir, executor):
    """LinCov told the altimeter is three times noisier than the Monte Carlo flies it: the
    check names the altimeter's innovations, farther out than any other sensor's."""
    sc = load_scenario("high")
    wrong = sc.with_overrides({"sensors.altimeter.noise_m": [3.0, 15.0, 30.0]})
    lin = linear_limit(sc, limit_dir, runs=300, seed=5, executor=executor,
                       _lincov_scenario=wrong)
    t = lin.table
    sensors = t[t["kind"] == "sensor"].set_index("item")
    alt = sensors.loc["altimeter"]
    assert not alt["ok"] and alt["value"] < alt["lo"], lin.failures()
    assert (sensors["value"] - 1.0).abs().idxmax() == "altimeter"
    assert any("sensor altimeter" in line for line in lin.failures())
    assert not lin.ok


def test_check_reads_the_comparison_and_the_residual_summary():
    """check_linear_limit on a hand-made comparison: the items and their band."""
    import pandas as pd

    from validation.compare import CHECKPOINTS
    from validation.harness import OUTPUTS

    class _Cp:
        def __init__(self, time):
            self.time = time

    rows = [{"time": float(k), "output": name, "ratio": 1.0}
            for k, _ in enumerate(CHECKPOINTS) for name in OUTPUTS]
    rows[3]["ratio"] = 1.5
    comp = type("C", (), {"table": pd.DataFrame(rows),
                          "checkpoints": {c: _Cp(float(k)) for k, c in enumerate(CHECKPOINTS)}})
    resid = {"sensors": {"altimeter": {"updates": 40, "ratio_median": 0.5},
                         "velocimeter": {"updates": 40, "ratio_median": 1.01},
                         "trn_angles": {"updates": 0, "ratio_median": None}}}
    t = check_linear_limit(comp, resid, 200)
    assert len(t) == len(OUTPUTS) * len(CHECKPOINTS) + 2
    lo, hi = equality_band(200, alpha=0.05 / (2 * len(t)), about_zero=True)
    assert t["lo"].iloc[0] == pytest.approx(lo) and t["hi"].iloc[0] == pytest.approx(hi)
    bad = t[~t["ok"]]
    assert list(zip(bad["kind"], bad["item"])) == [("state", list(OUTPUTS)[3]),
                                                    ("sensor", "altimeter")]
