"""The linear-limit check (``lunarnav verify --linear-limit``): every source at 1/100, the
Monte Carlo must be LinCov within the sampling noise, state by state and sensor by sensor.

The sensor items' rule (the median, 5th and 95th percentiles over updates of the innovation
ratio, each against a band that Markov's inequality makes valid whatever the correlation
between updates) is checked here on synthetic campaigns whose innovations are correlated
across updates as a filter's are; the bounds come from the number of synthetic campaigns
(binomial, 99 %).
"""

import numpy as np
import pandas as pd
import pytest
from scipy import stats

from lunarnav.scenario import load_scenario
from lunarnav_cli.main import main
from validation.compare import CHECKPOINTS
from validation.executors import LocalProcessExecutor
from validation.harness import OUTPUTS
from validation.linear_limit import (SENSOR_STATISTICS, check_linear_limit, linear_limit,
                                     linear_limit_scenario, sensor_bands)
from validation.statistics import equality_band

_PERCENTILE = {stat: q for stat, q, _ in SENSOR_STATISTICS}


def _ratios(rng, campaigns, runs, updates, rho, sigma):
    """Innovation ratios sqrt(mean nu^2) (campaigns, updates) of synthetic campaigns; the
    innovations are AR(1) across updates (correlation ``rho`` between neighbours) with true
    sigma ``sigma`` (a number, or one per update) against a predicted sigma of 1."""
    nu = np.empty((campaigns, runs, updates))
    nu[..., 0] = rng.standard_normal((campaigns, runs))
    c = np.sqrt(1.0 - rho * rho)
    for u in range(1, updates):
        nu[..., u] = rho * nu[..., u - 1] + c * rng.standard_normal((campaigns, runs))
    return np.asarray(sigma) * np.sqrt(np.mean(nu * nu, axis=1))


def _alarms(ratios, runs, level):
    """Per statistic, the campaigns whose statistic is outside its band."""
    bands = sensor_bands(runs, ratios.shape[1], level)
    out = {}
    for stat, (lo, hi) in bands.items():
        v = np.percentile(ratios, _PERCENTILE[stat], axis=1)
        out[stat] = (~np.isnan(lo) & (v < lo)) | (~np.isnan(hi) & (v > hi))
    return out


@pytest.mark.parametrize("rho", [0.0, 0.9, 0.999])
def test_each_sensor_statistic_keeps_its_false_alarm_rate_whatever_the_correlation(rho):
    level, runs, campaigns = 0.05, 200, 2000
    rng = np.random.default_rng(20261224)
    ratios = _ratios(rng, campaigns, runs, 60, rho, 1.0)
    bound = stats.binom.ppf(0.99, campaigns, level)
    for stat, alarm in _alarms(ratios, runs, level).items():
        assert np.count_nonzero(alarm) <= bound, (stat, np.count_nonzero(alarm))


def test_the_sensor_statistics_see_a_wrong_innovation_covariance():
    """At the default 300 runs and the level of a family of 63 items, correlated updates and
    all: a 20 % error of every predicted innovation sigma (the size a wrong partial makes at
    the least) is seen by the median, and a noise three times too large on a third of the
    updates only (one noise band of an altimeter) by the 5th percentile, in nearly every
    campaign."""
    runs, campaigns, updates = 300, 400, 60
    rng = np.random.default_rng(7)
    level = 0.05 / 63
    floor = stats.binom.ppf(0.01, campaigns, 0.95)
    for sigma in (1.2, 0.8):
        seen = _alarms(_ratios(rng, campaigns, runs, updates, 0.9, sigma), runs, level)
        assert np.count_nonzero(seen["median"]) >= floor, (sigma, seen)
    band = np.where(np.arange(updates) < updates // 3, 1.0 / 3.0, 1.0)
    seen = _alarms(_ratios(rng, campaigns, runs, updates, 0.9, band), runs, level)
    assert np.count_nonzero(seen["p05"]) >= floor
    assert np.count_nonzero(seen["median"]) < floor   # the median alone would miss it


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
    # the sensors with updates (TRN is off in the high baseline), three statistics each
    assert sorted(t[t["kind"] == "sensor"]["item"]) == sorted(
        3 * ["star_camera", "altimeter", "velocimeter"])
    assert lin.ok, lin.failures()


@pytest.mark.slow  # reuses the campaign above
def test_linear_limit_names_a_mistuned_sensor(limit_dir, executor):
    """LinCov told the altimeter is three times noisier than the Monte Carlo flies it: the
    noise dominates the innovation in part of the flight only, so the median moves little,
    and the 5th percentile names the altimeter, and no other sensor."""
    sc = load_scenario("high")
    wrong = sc.with_overrides({"sensors.altimeter.noise_m": [3.0, 15.0, 30.0]})
    lin = linear_limit(sc, limit_dir, runs=300, seed=5, executor=executor,
                       _lincov_scenario=wrong)
    t = lin.table
    bad = t[(t["kind"] == "sensor") & ~t["ok"]]
    assert set(bad["item"]) == {"altimeter"}, lin.failures()
    p05 = t[(t["item"] == "altimeter") & (t["statistic"] == "p05")].iloc[0]
    assert p05["value"] < p05["lo"]
    assert any(line.startswith("linear limit: sensor altimeter: 5th percentile")
               for line in lin.failures())
    assert not lin.ok


def test_check_reads_the_comparison_and_the_residual_summary():
    """check_linear_limit on a hand-made comparison: the items and their bands."""

    class _Cp:
        def __init__(self, time):
            self.time = time

    rows = [{"time": float(k), "output": name, "ratio": 1.0}
            for k, _ in enumerate(CHECKPOINTS) for name in OUTPUTS]
    rows[3]["ratio"] = 1.5
    comp = type("C", (), {"table": pd.DataFrame(rows),
                          "checkpoints": {c: _Cp(float(k)) for k, c in enumerate(CHECKPOINTS)}})
    ok = {"ratio_median": 1.0, "ratio_p05": 0.95, "ratio_p95": 1.05}
    resid = {"sensors": {"altimeter": {"updates": 40, "rows": 1, **ok, "ratio_median": 0.5},
                         "velocimeter": {"updates": 40, "rows": 3, **ok, "ratio_p05": 0.3},
                         "star_camera": {"updates": 40, "rows": 3, **ok},
                         "trn_angles": {"updates": 0, "ratio_median": None}}}
    t = check_linear_limit(comp, resid, 200)
    k = len(OUTPUTS) * len(CHECKPOINTS) + 3 * len(SENSOR_STATISTICS)
    assert len(t) == k
    lo, hi = equality_band(200, alpha=0.05 / k, about_zero=True)
    assert t["lo"].iloc[0] == pytest.approx(lo) and t["hi"].iloc[0] == pytest.approx(hi)
    bad = t[~t["ok"]]
    assert list(zip(bad["kind"], bad["item"], bad["statistic"])) == [
        ("state", list(OUTPUTS)[3], "sigma ratio"), ("sensor", "altimeter", "median"),
        ("sensor", "velocimeter", "p05")]
    vel = sensor_bands(200, 120, 0.05 / k)
    row = t[(t["item"] == "velocimeter") & (t["statistic"] == "p05")].iloc[0]
    assert row["lo"] == pytest.approx(vel["p05"][0]) and np.isnan(row["hi"])
    # a one-sided band is wider on its side than the median's two-sided one is on its own
    assert vel["p05"][0] < vel["median"][0] < 1.0 < vel["median"][1] < vel["p95"][1]
