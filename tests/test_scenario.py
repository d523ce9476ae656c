"""Scenario files, loader, validation and the ``lunarnav scenario`` command."""

import json
import math
import re
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

from lunarnav_cli import main as cli
from lunarnav.scenario import (SOURCE_NAMES, ActuatorConfig, Scenario, ScenarioError, TrajectoryConfig,
                               VehicleConfig, _build, available_scenarios, load_scenario, schema_rows)
from lunarnav.states import PARAM_BLOCKS, TRUTH, param_offset

ROOT = Path(__file__).resolve().parents[1]
HIGH_TOML = ROOT / "lunarnav" / "scenarios" / "high.toml"
DEG = math.pi / 180.0
ARCSEC = DEG / 3600.0


@pytest.fixture(scope="module")
def high():
    return load_scenario("high")


@pytest.fixture(scope="module")
def low():
    return load_scenario("low")


def variant(tmp_path, old, new, name="variant.toml"):
    """high.toml with exactly one occurrence of ``old`` replaced by ``new``."""
    text = HIGH_TOML.read_text()
    assert text.count(old) == 1, f"{old!r} must occur once in high.toml"
    p = tmp_path / name
    p.write_text(text.replace(old, new))
    return p


def error_of(tmp_path, old, new):
    with pytest.raises(ScenarioError) as info:
        load_scenario(variant(tmp_path, old, new))
    return str(info.value)


# ------------------------------------------------------------------ baselines


def test_shipped_scenarios_listed():
    assert available_scenarios() == ("high", "high-paper", "low", "low-paper")


@pytest.mark.parametrize("name", ["high", "low"])
def test_baseline_loads_by_name_and_path(name):
    by_name = load_scenario(name)
    by_path = load_scenario(str(ROOT / "lunarnav" / "scenarios" / f"{name}.toml"))
    assert isinstance(by_name, Scenario)
    assert by_name == by_path
    assert by_name.content_hash == by_path.content_hash
    assert re.fullmatch(r"[0-9a-f]{64}", by_name.content_hash)
    assert by_name.name == name and by_name.trajectory.name == name
    assert isinstance(by_name.trajectory, TrajectoryConfig)
    assert isinstance(by_name.vehicle, VehicleConfig)


@pytest.mark.parametrize("name", ["high", "low"])
def test_baseline_round_trips_through_toml(name, tmp_path):
    s = load_scenario(name)
    p = tmp_path / f"{name}_copy.toml"
    p.write_text(s.to_toml())
    s2 = load_scenario(p)
    assert s2 == s
    assert s2.content_hash == s.content_hash
    assert s2.to_dict() == s.to_dict()


def test_hash_tracks_content(high):
    changed = high.with_overrides({"sensors.gyro.bias_deg_per_h": 0.03})
    assert changed.content_hash != high.content_hash
    back = changed.with_overrides({"sensors.gyro.bias_deg_per_h": 0.02})
    assert back.content_hash == high.content_hash and back == high


def test_trajectory_values(high, low):
    # docs/model_reference.md, "Reference trajectories"
    t = high.trajectory
    assert (t.orbit_altitude, t.perilune_altitude, t.pdi_range, t.pdi_altitude) == (100e3, 16790.0, 300e3, 17e3)
    assert t.braking_duration == 298.3 and t.approach_duration == 55.8
    assert t.high_gate_range == 5e3 and t.high_gate_altitude == 5850.0
    assert t.high_gate_velocity == (232.2, -68.7)
    assert t.vd_gate_altitude == 3000.0 and t.vd_gate_velocity == (0.0, -35.0)
    assert t.vd_gate_acceleration == (0.0, 0.0) and t.vd_deceleration == 2.0
    assert (t.touchdown_speed, t.open_loop_time, t.trn_region_duration) == (1.0, 2.0, 60.0)
    assert (t.site_latitude, t.site_longitude, t.orbit_inclination) == (0.0, 0.0, 0.0)
    t = low.trajectory
    assert (t.perilune_altitude, t.pdi_range, t.pdi_altitude) == (18980.0, 312e3, 19.2e3)
    assert t.braking_duration == 158.5 and t.approach_duration == 195.5
    assert t.high_gate_range == pytest.approx(99.6e3) and t.high_gate_altitude == pytest.approx(16180.0)
    assert t.high_gate_velocity == (1002.4, -57.4)
    assert t.vd_gate_altitude == 200.0 and t.vd_gate_velocity == (0.0, -23.0)
    assert t.vd_gate_acceleration == (-5.32, 1.53) and t.vd_deceleration == 1.32
    assert high.vehicle.initial_thrust_accel == 4.40 and low.vehicle.initial_thrust_accel == 4.25
    assert high.vehicle.isp == 450.0 and (high.vehicle.throttle_min, high.vehicle.throttle_max) == (0.15, 1.0)


def test_trn_windows_and_table8(high, low):
    assert high.trn.window("I") == (388.0, 448.0) and high.trn.window("IV") == (208.0, 268.0)
    assert low.trn.window("I") == (311.0, 371.0) and low.trn.window("IV") == (131.0, 191.0)
    assert high.trn.window("V") == (-60.0, 0.0)
    assert high.trn.table8.III_altitude == (4e3, 8e3)
    assert low.trn.table8.IV_range == (75e3, 135e3)
    assert list(high.trn.measurement_times("II", "start")) == [328.0]
    assert list(high.trn.measurement_times("II", "30s")) == [328.0, 358.0]
    assert list(high.trn.measurement_times("II", "10s")) == [328.0 + 10 * k for k in range(6)]
    assert high.trn.measurement_times("none").size == 0
    assert high.trn.region == "none"


# ------------------------------------------------------------------ conversions (hand values)


def test_conversions_against_hand_values(high):
    env, sen = high.environment, high.sensors
    assert env.gravity.sigma == pytest.approx(2.0e-4, rel=1e-12)           # 20 mGal
    assert env.gravity.compensated_sigma == pytest.approx(2.0e-5, rel=1e-12)
    assert env.gravity.correlation_distance == 400e3
    assert sen.accelerometer.bias == pytest.approx(2.942e-4, rel=1e-3)    # 30 ug
    assert sen.accelerometer.bias == pytest.approx(30e-6 * 9.80665, rel=1e-12)
    assert sen.gyro.bias == pytest.approx(9.696e-8, rel=1e-3)             # 0.02 deg/h
    assert sen.star_camera.misalignment == pytest.approx(2.424e-4, rel=1e-3)  # 50 arcsec
    assert sen.gyro.angle_random_walk == pytest.approx(8.727e-7, rel=1e-3)    # 0.00005 deg/sqrt(s)
    assert sen.accelerometer.random_walk == pytest.approx(1.7e-4, rel=1e-12)
    assert sen.accelerometer.scale_factor == pytest.approx(66e-6, rel=1e-12)
    assert sen.altimeter.scale_factor == pytest.approx(1e-3, rel=1e-12)       # 0.1 %
    assert sen.trn_position.scale_factor == pytest.approx(1e-4, rel=1e-12)    # 0.01 %
    assert env.nongrav.noise == pytest.approx(4e-4, rel=1e-12)
    assert high.process_noise_psd()["nongrav"] == pytest.approx(1.6e-7, rel=1e-12)
    assert env.map_tie.north_east == pytest.approx(100.0 / 3.0) and env.map_tie.radial == pytest.approx(10 / 3)
    assert env.map.far == pytest.approx(100.0) and env.map.near == pytest.approx(10.0)
    assert env.map.correlation_distance == math.inf
    assert sen.accelerometer.bias_tau == math.inf and sen.altimeter.bias_tau == 100.0
    assert high.actuators.thrust.misalignment == pytest.approx(0.05 * DEG, rel=1e-12)
    assert high.actuators.thrust.scale_factor == pytest.approx(5e-3, rel=1e-12)
    assert sen.altimeter.noise_band_edges == (10.0, 2e3, 20e3, 120e3)
    assert sen.altimeter.noise_at(1e3) == 1.0 and sen.altimeter.noise_at(5e3) == 5.0
    assert sen.altimeter.noise_at(50e3) == 10.0
    assert high.initial_error.attitude == pytest.approx(50 * ARCSEC, rel=1e-12)


def test_param_sigma_tau_layout(high):
    sigma, tau = high.param_sigma_tau()
    assert sigma.shape == tau.shape == (63,) and sigma.dtype == np.float64
    sen = high.sensors

    def blk(name):
        k = param_offset(name)
        n = dict(PARAM_BLOCKS)[name]
        return sigma[k:k + n], tau[k:k + n]

    assert np.allclose(blk("accel_b")[0], sen.accelerometer.bias) and np.all(np.isinf(blk("accel_b")[1]))
    assert np.allclose(blk("gyro_b")[0], sen.gyro.bias)
    assert np.allclose(blk("vel_f")[0], 1e-3) and np.all(blk("vel_f")[1] == 100.0)
    assert np.allclose(blk("trnpos_b")[0], [10.0, 10.0, 2.0]) and np.all(blk("trnpos_b")[1] == 100.0)
    assert np.allclose(blk("trnang_eps")[0], 100 * ARCSEC)
    assert np.allclose(blk("alt_b")[0], 0.5) and blk("alt_b")[1][0] == 100.0
    assert blk("alt_terrain")[0][0] == 33.0 and math.isnan(blk("alt_terrain")[1][0])
    assert np.allclose(blk("thrust_b")[0], 1e-3) and np.allclose(blk("torque_b")[0], 1.0)
    # distance-correlated terrain state: tau = d / |v|
    _, tau_v = high.param_sigma_tau(speed=20.0)
    assert tau_v[param_offset("alt_terrain")] == pytest.approx(0.5)
    # offsets agree with the truth layout
    assert TRUTH["params"].start + param_offset("starcam_eps") == TRUTH["starcam_eps"].start


def test_sources_switch_and_scale(high):
    only = high.with_sources(only=("gravity",))
    sigma, _ = only.param_sigma_tau()
    assert np.all(sigma == 0.0)
    env_sigma, env_d = only.env_sigma_distance()
    assert np.all(env_sigma[:3] == 0.0) and np.allclose(env_sigma[3:], 2e-4) and np.all(env_d[3:] == 400e3)
    assert np.all(only.initial_covariance_lvlh() == 0.0)
    assert np.all(only.measurement_noise("velocimeter") == 0.0)
    # the filter keeps its models unless follow_sources
    assert np.array_equal(only.param_sigma_tau("filter")[0], high.param_sigma_tau("filter")[0])
    follow = only.with_overrides({"filter.follow_sources": True})
    assert np.all(follow.param_sigma_tau("filter")[0] == 0.0)
    without = high.with_sources(without=("accel",))
    s0, s1 = high.param_sigma_tau()[0], without.param_sigma_tau()[0]
    acc = slice(param_offset("accel_f"), param_offset("accel_b") + 3)
    assert np.all(s1[acc] == 0.0) and np.array_equal(np.delete(s0, np.r_[acc]), np.delete(s1, np.r_[acc]))
    scaled = high.with_overrides({"sources.gyro.scale": 2.0})
    g = slice(param_offset("gyro_f"), param_offset("gyro_b") + 3)
    assert np.allclose(scaled.param_sigma_tau()[0][g], 2.0 * s0[g])
    assert scaled.process_noise_psd()["gyro"] == pytest.approx(4.0 * high.process_noise_psd()["gyro"])
    with pytest.raises(ScenarioError, match=r"^sources\.bogus: unknown source"):
        high.with_sources(without=("bogus",))
    assert len(SOURCE_NAMES) == 14


def test_initial_covariance(high):
    p = high.initial_covariance_lvlh()
    sd = np.sqrt(np.diag(p))
    assert np.allclose(sd, [1500.0, 200.0, 50.0, 0.047, 0.2, 1.5])
    assert p[0, 5] / (sd[0] * sd[5]) == pytest.approx(-0.9)
    assert p[3, 2] / (sd[3] * sd[2]) == pytest.approx(-0.9)
    assert np.array_equal(p, p.T)
    np.linalg.cholesky(p)
    low_set = high.with_overrides({"initial_error.set": "low"}).initial_covariance_lvlh()
    assert np.allclose(np.sqrt(np.diag(low_set)), [86.0, 70.0, 10.0, 0.0095, 0.07, 0.0814])
    hi_set = high.with_overrides({"initial_error.set": "high"}).initial_covariance_lvlh()
    assert np.allclose(np.sqrt(np.diag(hi_set)), [10000.0, 1000.0, 300.0, 0.28, 1.0, 9.5])
    mt = high.map_tie_covariance_site()
    assert np.allclose(np.sqrt(np.diag(mt)), [10 / 3, 100 / 3, 100 / 3])


def test_filter_copy_defaults_to_truth_and_overrides(high):
    assert high.models("filter") == high.models("truth")
    assert np.array_equal(high.param_sigma_tau("filter")[0], high.param_sigma_tau("truth")[0])
    f = high.with_overrides({"filter.overrides": {"sensors.gyro.bias_deg_per_h": 0.04},
                             "filter.noise_scale.velocimeter": 4.0,
                             "filter.process_noise_scale": 2.0})
    k = param_offset("gyro_b")
    assert f.param_sigma_tau("filter")[0][k] == pytest.approx(2 * f.param_sigma_tau("truth")[0][k])
    assert np.allclose(f.measurement_noise("velocimeter", "filter"), 2 * f.measurement_noise("velocimeter"))
    assert f.process_noise_psd("filter")["nongrav"] == pytest.approx(2 * f.process_noise_psd()["nongrav"])
    assert f.content_hash != high.content_hash


def test_mount_dcm_and_gains(high):
    t = high.mount_dcm("velocimeter")
    assert np.allclose(t[2], np.array([-1.0, 0.0, 1.0]) / math.sqrt(2.0))  # boresight (z_l - x_l)/sqrt 2
    g = high.control_gains()
    assert g["K_r"] == pytest.approx(0.0025) and g["K_v"] == pytest.approx(0.07)
    assert np.allclose(np.diag(g["K_theta"]), [1.2e5, 1.5e5, 1.5e5])
    assert np.allclose(np.diag(g["K_omega"]), 1.4 * np.array([1.2e5, 1.5e5, 1.5e5]))


# ------------------------------------------------------------------ validation, one test per class


def test_unknown_key_with_unit_suggestion(tmp_path):
    msg = error_of(tmp_path, "bias_ug = 30.0", "bias_m = 30.0")
    assert msg.startswith("sensors.accelerometer.bias_m: ")
    assert "bias_ug" in msg and "missing" not in msg


def test_unknown_key_plain(tmp_path):
    msg = error_of(tmp_path, "rate_hz = 0.5\nmount_rotvec_deg = [90.0",
                   "rate_hz = 0.5\nframe_rate_hz = 1.0\nmount_rotvec_deg = [90.0")
    assert msg.startswith("sensors.star_camera.frame_rate_hz: unknown key")


def test_three_sigma_key_required(tmp_path):
    msg = error_of(tmp_path, "north_east_3sigma_m = 100.0", "north_east_m = 33.3")
    assert msg.startswith("environment.map_tie.north_east_m: ") and "north_east_3sigma_m" in msg


def test_missing_key(tmp_path):
    msg = error_of(tmp_path, "noise_m_per_s = 0.5\n", "")
    assert msg.startswith("sensors.velocimeter.noise_m_per_s: missing key")


def test_missing_table(tmp_path):
    text = HIGH_TOML.read_text()
    start = text.index("[control]")
    end = text.index("# ---", start)
    p = tmp_path / "no_control.toml"
    p.write_text(text[:start] + text[end:])
    with pytest.raises(ScenarioError, match=r"^control: missing table"):
        load_scenario(p)


def test_wrong_type_string(tmp_path):
    msg = error_of(tmp_path, "isp_s = 450.0", 'isp_s = "450"')
    assert msg.startswith("vehicle.isp_s: expected a number")


def test_bool_is_not_a_number(tmp_path):
    msg = error_of(tmp_path, "bias_deg_per_h = 0.02", "bias_deg_per_h = true")
    assert msg.startswith("sensors.gyro.bias_deg_per_h: expected a number, got a boolean")


def test_number_is_not_a_bool(tmp_path):
    msg = error_of(tmp_path, "use_in_coast = false", "use_in_coast = 0")
    assert msg.startswith("sensors.accelerometer.use_in_coast: expected true or false")


def test_wrong_vector_length(tmp_path):
    msg = error_of(tmp_path, "inertia_kg_m2 = [1.2e5, 1.5e5, 1.5e5]", "inertia_kg_m2 = [1.2e5, 1.5e5]")
    assert msg.startswith("vehicle.inertia_kg_m2: expected 3 numbers")


def test_negative(tmp_path):
    msg = error_of(tmp_path, "bias_m = 0.5", "bias_m = -0.5")
    assert msg.startswith("sensors.altimeter.bias_m: must be >= 0")


def test_zero_where_positive(tmp_path):
    msg = error_of(tmp_path, "dynamics_step_s = 0.02", "dynamics_step_s = 0.0")
    assert msg.startswith("simulation.dynamics_step_s: must be > 0")
    msg = error_of(tmp_path, "bias_tau_s = 100.0\nscale_factor_percent = 0.1                #",
                   "bias_tau_s = 0.0\nscale_factor_percent = 0.1                #")
    assert msg.startswith("sensors.altimeter.bias_tau_s: must be > 0")


def test_nan_rejected(tmp_path):
    msg = error_of(tmp_path, "sigma_mgal = 20.0", "sigma_mgal = nan")
    assert msg.startswith("environment.gravity.sigma_mgal: NaN is not allowed")


def test_inf_rejected_where_meaningless(tmp_path):
    msg = error_of(tmp_path, "noise_arcsec = 50.0", "noise_arcsec = inf")
    assert msg.startswith("sensors.star_camera.noise_arcsec: must be finite")


def test_inf_tau_and_distance_accepted(high, tmp_path):
    s = load_scenario(variant(tmp_path, "correlation_distance_km = 400.0", "correlation_distance_km = inf"))
    assert s.environment.gravity.correlation_distance == math.inf
    assert high.sensors.gyro.bias_tau == math.inf
    msg = error_of(tmp_path, "correlation_distance_km = 400.0", "correlation_distance_km = -inf")
    assert msg.startswith("environment.gravity.correlation_distance_km: must be finite")


def test_not_positive_definite(tmp_path):
    text = HIGH_TOML.read_text()
    sec = text.index("[initial_error.sets.high]")
    new = text[:sec] + text[sec:].replace("corr_downrange_altitude_rate = -0.9",
                                          "corr_downrange_altitude_rate = 1.0", 1)
    p = tmp_path / "npd.toml"
    p.write_text(new)
    with pytest.raises(ScenarioError, match=r"^initial_error\.sets\.high: .*not positive definite"):
        load_scenario(p)


def test_operating_range_empty(tmp_path):
    msg = error_of(tmp_path, "min_altitude_km = 0.01\nmax_altitude_km = 20.0",
                   "min_altitude_km = 20.0\nmax_altitude_km = 20.0")
    assert msg.startswith("sensors.altimeter.max_altitude_km: operating range is empty")


def test_correlation_out_of_range(high):
    with pytest.raises(ScenarioError, match=r"^initial_error\.sets\.low\.corr_downrange_rate_altitude: "
                                            r"a correlation must lie in \[-1, 1\]"):
        high.with_overrides({"initial_error.sets.low.corr_downrange_rate_altitude": -1.5})


@pytest.mark.parametrize("key, value, path", [
    ("trn.region", "VI", "trn.region: unknown value 'VI'"),
    ("trn.schedule", "20s", "trn.schedule: unknown value '20s'"),
    ("initial_error.set", "medium", "initial_error.set: unknown initial-error set 'medium'"),
])
def test_unknown_enum(high, key, value, path):
    with pytest.raises(ScenarioError) as info:
        high.with_overrides({key: value})
    assert str(info.value).startswith(path)


def test_cross_checks(high):
    with pytest.raises(ScenarioError, match=r"^trn\.region: region 'III' selected but"):
        high.with_overrides({"trn.region": "III"})
    ok = high.with_overrides({"trn.region": "III", "sensors.trn_angles.enabled": True})
    assert ok.trn.window() == (268.0, 328.0)
    with pytest.raises(ScenarioError, match=r"^trajectory\.vd_gate_altitude_m: must be below"):
        high.with_overrides({"trajectory.vd_gate_altitude_m": 6000.0})
    with pytest.raises(ScenarioError, match=r"^simulation\.imu_step_s: must be an integer multiple"):
        high.with_overrides({"simulation.imu_step_s": 0.05, "simulation.dynamics_step_s": 0.03})
    with pytest.raises(ScenarioError, match=r"^sensors\.gyro\.enabled: .*model-replacement"):
        high.with_overrides({"sensors.gyro.enabled": False})
    with pytest.raises(ScenarioError, match=r"^trn\.windows\.II_s: window lasts 50 s"):
        high.with_overrides({"trn.windows.II_s": [328.0, 378.0]})


def test_with_overrides_validates_and_converts(high):
    s = high.with_overrides({"sensors.altimeter.max_altitude_km": 120})
    assert s.sensors.altimeter.max_altitude == 120e3
    assert high.sensors.altimeter.max_altitude == 20e3  # original untouched
    with pytest.raises(ScenarioError, match=r"^sensors\.altimeter\.max_altitude_km: must be > 0"):
        high.with_overrides({"sensors.altimeter.max_altitude_km": -1})
    with pytest.raises(ScenarioError, match=r"^sensors\.altimeter\.max_altitude_m: unknown key"):
        high.with_overrides({"sensors.altimeter.max_altitude_m": 120e3})


def test_filter_override_validation(high):
    with pytest.raises(ScenarioError, match=r"^filter\.overrides\.sensors\.gyro\.bias_ug: .*bias_deg_per_h"):
        high.with_overrides({"filter.overrides": {"sensors.gyro.bias_ug": 1.0}})
    with pytest.raises(ScenarioError, match=r"^filter\.overrides\.trajectory\.name: only error-model"):
        high.with_overrides({"filter.overrides": {"trajectory.name": "x"}})


def test_several_errors_reported_together(tmp_path):
    p = variant(tmp_path, "bias_ug = 30.0\nbias_tau_s = inf", "bias_ug = -30.0\nbias_tau_s = nan")
    with pytest.raises(ScenarioError) as info:
        load_scenario(p)
    paths = [path for path, _ in info.value.errors]
    assert paths == ["sensors.accelerometer.bias_ug", "sensors.accelerometer.bias_tau_s"]


def test_base_merge_and_file_errors(tmp_path):
    p = tmp_path / "mine.toml"
    p.write_text('base = "high"\nname = "mine"\n[sensors.altimeter]\nmax_altitude_km = 120.0\n')
    s = load_scenario(p)
    assert s.name == "mine" and s.sensors.altimeter.max_altitude == 120e3
    assert s.sensors.altimeter.bias == 0.5 and s.trajectory.name == "high"
    with pytest.raises(ScenarioError, match=r"^nosuch: unknown scenario; shipped scenarios: high, high-paper, low, low-paper"):
        load_scenario("nosuch")
    with pytest.raises(ScenarioError, match=r"no such scenario file"):
        load_scenario(tmp_path / "absent.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("name = \n")
    with pytest.raises(ScenarioError, match=r"TOML syntax error"):
        load_scenario(bad)


def test_docs_list_every_key():
    doc = (ROOT / "docs" / "scenarios.md").read_text()
    missing = [r["path"] for r in schema_rows() if f"`{r['path']}`" not in doc]
    assert not missing, f"docs/scenarios.md lacks {missing}"


# ------------------------------------------------------------------ command line


def test_cli_show_table(capsys, high):
    assert cli.main(["scenario", "show", "high"]) == 0
    out = capsys.readouterr().out
    assert high.content_hash in out
    line = next(ln for ln in out.splitlines() if ln.startswith("sensors.accelerometer.bias "))
    assert "m/s^2" in line and "bias_ug = 30" in line and "0.000294" in line


def test_cli_show_json(capsys, low):
    assert cli.main(["scenario", "show", "low", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["content_hash"] == low.content_hash
    v = data["values"]
    assert v["environment"]["gravity"]["sigma"] == pytest.approx(2e-4)
    assert v["environment"]["map"]["correlation_distance"] == "inf"
    assert v["trajectory"]["pdi_range"] == 312000.0


def test_cli_list_and_set(capsys):
    assert cli.main(["scenario", "list"]) == 0
    assert capsys.readouterr().out.split()[0] == "high"
    assert cli.main(["scenario", "show", "high", "--json", "--set", "sensors.altimeter.max_altitude_km=2"]) == 0
    assert json.loads(capsys.readouterr().out)["values"]["sensors"]["altimeter"]["max_altitude"] == 2000.0


def test_cli_bad_scenario_exit_2(capsys, tmp_path):
    p = variant(tmp_path, "bias_ug = 30.0", "bias_m = 30.0")
    assert cli.main(["scenario", "show", str(p)]) == 2
    assert "sensors.accelerometer.bias_m: " in capsys.readouterr().err


def test_installed_console_script():
    exe = Path(sys.executable).parent / "lunarnav"
    assert exe.exists(), "the lunarnav console script is not installed next to the interpreter"
    res = subprocess.run([str(exe), "scenario", "show", "high", "--json"], capture_output=True, text=True,
                         timeout=120)
    assert res.returncode == 0, res.stderr
    assert json.loads(res.stdout)["values"]["trajectory"]["vd_gate_altitude"] == 3000.0


def test_raw_dict_build_matches_file():
    with open(HIGH_TOML, "rb") as fh:
        raw = tomllib.load(fh)
    assert _build(raw) == load_scenario("high")


def test_hashable_and_vector_filter_override_round_trip(high, tmp_path):
    assert {high: 1}[load_scenario("high")] == 1  # usable as a cache key
    f = high.with_overrides({"filter.overrides": {"sensors.velocimeter.mount_rotvec_deg": [0.0, -44.0, 0.0]}})
    assert not np.allclose(f.mount_dcm("velocimeter", "filter"), f.mount_dcm("velocimeter"))
    p = tmp_path / "f.toml"
    p.write_text(f.to_toml())
    g = load_scenario(p)
    assert g == f and g.content_hash == f.content_hash and hash(g) == hash(f)


def test_trn_angles_sigma_fraction_scales_bias_and_noise():
    """sensors.trn_angles.sigma_fraction: bias and noise 1-sigma = fraction x sigma_ang."""
    from lunarnav.states import param_offset

    sc = load_scenario("high")
    third = sc.with_overrides({"sensors.trn_angles.sigma_fraction": 1.0 / 3.0})
    sa = sc.sensors.trn_angles.sigma_ang
    assert third.sensors.trn_angles.sigma_ang == sa
    np.testing.assert_allclose(third.measurement_noise("trn_angles"), np.full(2, sa / 3.0))
    np.testing.assert_allclose(sc.measurement_noise("trn_angles"), np.full(2, sa))
    k = param_offset("trnang_eps")
    for which in ("truth", "filter"):
        sig, _ = third.param_sigma_tau(which)
        np.testing.assert_allclose(sig[k:k + 3], sa / 3.0)
    with pytest.raises(ScenarioError, match="sensors.trn_angles.sigma_fraction"):
        sc.with_overrides({"sensors.trn_angles.sigma_fraction": -1.0})


def test_filter_overrides_must_be_a_table(high):
    with pytest.raises(ScenarioError, match=r"^filter\.overrides: expected a table of dotted keys"):
        high.with_overrides({"filter.overrides": 3})
    nested = high.with_overrides({"filter.overrides": {"sensors": {"gyro": {"bias_deg_per_h": 0.04}}}})
    assert nested.filter.overrides == (("sensors.gyro.bias_deg_per_h", 0.04),)


def test_thrust_and_torque_tables_keep_their_own_units(high):
    assert isinstance(high.actuators.thrust, ActuatorConfig)
    assert isinstance(high.actuators.torque, ActuatorConfig)
    assert high.actuators.torque.bias == 1.0 and high.actuators.thrust.bias == pytest.approx(1e-3)
    with pytest.raises(ScenarioError, match=r"^actuators\.torque\.bias_m_per_s2: unknown key \(unit "
                                            r"mix-up\?\): written in m/s\^2, but bias is expected in "
                                            r"N m; use bias_n_m"):
        high.with_overrides({"actuators.torque.bias_m_per_s2": 1.0})


def test_every_file_field_is_declared_with_its_key():
    """Each dataclass field read from a file carries its key metadata; only derived fields
    (the Scenario's provenance and ``[nominal]`` file, the filter's resolved models) do not."""
    import dataclasses

    from lunarnav import config_fields as schema

    derived = {"source_path", "content_hash", "nominal_file", "nominal_sha256", "_raw",
               "_entries", "models"}
    seen = set()

    def walk(cls):
        if cls in seen:
            return
        seen.add(cls)
        declared = {k.name for k in schema.keys(cls)}
        assert {f.name for f in dataclasses.fields(cls)} - declared <= derived, cls
        for k in schema.keys(cls):
            if k.item is not None:
                walk(k.item)

    walk(Scenario)
    assert len(seen) == 31
