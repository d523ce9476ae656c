"""Reference trajectories (trajectory.design), the nominal record, ``lunarnav trajectory``.

Reference figures: the trajectory design of docs/model_reference.md ("Reference
trajectories"), quoted next to each check with its tolerance.
"""

import argparse
import json
import math
import subprocess
import sys
import types

import numpy as np
import pytest

from lunarnav.constants import G0, GM_MOON, J2_MOON, OMEGA_MOON, R_J2_MOON, RHO_MOON
from lunarnav.frames import lvlh_dcm
from lunarnav.models.integrators import rk4_translational
from lunarnav.rotations import quat_conj, quat_mul, quat_propagate, quat_to_dcm, rotvec_from_quat
from lunarnav.scenario import ScenarioError, load_scenario
from trajectory import attitude as att
from trajectory import design as ref
from trajectory.nominal import NominalTrajectory, gravity_many, trn_regions_from_events

# design values (docs/model_reference.md, "Reference trajectories")
RECIPE = {
    "high": dict(pdi_alt=17.0e3, pdi_range=300.0e3, vd_alt=3000.0, deorbit_dv=19.0,
                 powered_dv=1939.0, land_after_pdi=448.1, mass_ratio=0.644,
                 regions=[(1.81, 0.0), (4.04, 0.61), (7.96, 14.5), (11.91, 47.95)]),
    "low": dict(pdi_alt=19.2e3, pdi_range=312.0e3, vd_alt=200.0, deorbit_dv=18.5,
                powered_dv=1805.0, land_after_pdi=370.7, mass_ratio=None,
                regions=[(2.41, 4.97), (7.99, 28.3), (13.85, 70.0), (17.42, 128.9)]),
}


def _configs(name):
    """Configs through load_scenario when the shipped scenario exists, else the recipe's."""
    try:
        sc = load_scenario(name)
    except (ScenarioError, FileNotFoundError, OSError):
        return ref.default_configs(name)
    return sc.trajectory, sc.vehicle


@pytest.fixture(scope="module", params=["high", "low"])
def nom(request):
    return ref.build_nominal(_configs(request.param))


def _k(nom, t):
    return nom.index(t + 1e-9)


# ------------------------------------------------------------------ recipe figures
def test_pdi_targets_and_conditions(nom):
    rec = RECIPE[nom.config.name]
    k = _k(nom, nom.events["pdi"])
    # targets are solved numerically: they must be hit to 1 m (recipe: 10 %)
    assert abs(nom.altitude()[k] - rec["pdi_alt"]) < 1.0
    assert abs(nom.range_to_site()[k] - rec["pdi_range"]) < 1.0
    r, v = nom.r_i[k], nom.v_i[k]
    fpa = math.degrees(math.asin(np.dot(r, v) / np.linalg.norm(r) / np.linalg.norm(v)))
    # recipe: flight-path angle about -0.13 deg, speed about 1690 m/s
    assert -0.16 < fpa < -0.10
    assert abs(np.linalg.norm(v) - 1690.0) < 10.0
    # recipe: coast about 3307 s (half period 3414 s)
    assert abs(nom.events["pdi"] - 3307.0) < 10.0


def test_deorbit_burn(nom):
    rec = RECIPE[nom.config.name]
    # recipe Delta-v 19.0 / 18.5 m/s on a point-mass Moon; J2 lowers it by ~0.2 m/s: 3 %
    assert abs(nom.info["deorbit_dv_mps"] - rec["deorbit_dv"]) < 0.03 * rec["deorbit_dv"]
    k1 = _k(nom, nom.events["deorbit_end"])
    burn = nom.a_thrust_i[:k1]
    assert np.all(nom.throttle[:k1] > 0) and np.all(nom.throttle[k1:_k(nom, nom.events["pdi"])] == 0)
    # retrograde: thrust opposite to the velocity
    cosang = np.sum(burn * nom.v_i[:k1], axis=1) / (
        np.linalg.norm(burn, axis=1) * np.linalg.norm(nom.v_i[:k1], axis=1))
    assert np.all(cosang < -1.0 + 1e-12)


def test_vertical_descent_gate_and_touchdown(nom):
    rec = RECIPE[nom.config.name]
    ev = nom.events
    alt = nom.altitude()
    assert abs(alt[_k(nom, ev["vertical_descent"])] - rec["vd_alt"]) < 0.1 * rec["vd_alt"]
    # phase durations from the configuration, on the 0.1 s grid
    assert ev["braking_end"] - ev["pdi"] == pytest.approx(nom.config.braking_duration, abs=1e-9)
    assert ev["vertical_descent"] - ev["braking_end"] == pytest.approx(
        nom.config.approach_duration, abs=1e-9)
    assert abs(ev["landing"] - ev["pdi"] - rec["land_after_pdi"]) < 0.15
    k = _k(nom, ev["landing"])
    assert k == len(nom.t) - 1
    speed = np.linalg.norm(nom.velocity_relative()[k])
    assert 0.8 <= speed <= 1.2  # recipe: 1 m/s
    assert abs(alt[k]) < 0.05 and nom.range_to_site()[k] < 0.05  # on the site


def test_high_gate(nom):
    cfg = nom.config
    k = _k(nom, nom.events["braking_end"])
    assert abs(nom.altitude()[k] - cfg.high_gate_altitude) < 5.0
    assert abs(nom.range_to_site()[k] - cfg.high_gate_range) < 5.0
    up = nom.r_i[k] / np.linalg.norm(nom.r_i[k])
    v = nom.velocity_relative()[k]
    assert np.dot(v, up) == pytest.approx(cfg.high_gate_velocity[1], abs=0.5)
    assert np.linalg.norm(v - np.dot(v, up) * up) == pytest.approx(cfg.high_gate_velocity[0], abs=0.5)


def test_table8_region_boundaries(nom):
    rec = RECIPE[nom.config.name]
    alt = nom.altitude() / 1e3
    rng = nom.range_to_site() / 1e3
    land = nom.events["landing"]
    for j, (a_ref, r_ref) in enumerate(rec["regions"]):
        k = _k(nom, land - 60.0 * (j + 1))
        assert abs(alt[k] - a_ref) <= 0.1 * a_ref
        # 10 %; for the ~0 km range (high, touchdown - 60 s) an absolute 0.05 km
        assert abs(rng[k] - r_ref) <= max(0.1 * r_ref, 0.05)
    # the region table follows the events
    regs = nom.trn_regions
    assert regs["I"] == pytest.approx((land - 60.0, land))
    assert regs["IV"] == pytest.approx((land - 240.0, land - 180.0))
    assert regs["V"] == pytest.approx((nom.events["pdi"] - 60.0, nom.events["pdi"]))


def test_throttle_limits_and_rocket_equation(nom):
    veh = nom.vehicle
    on = nom.throttle > 0
    assert np.max(nom.throttle) <= veh.throttle_max + 1e-12
    assert np.min(nom.throttle[on]) >= veh.throttle_min - 1e-12
    assert nom.info["throttle_saturated_steps"] == 0
    # powered flight thrusts at every step
    k_pdi = _k(nom, nom.events["pdi"])
    assert np.all(on[k_pdi:])
    # full throttle at PDI gives the configured thrust acceleration
    full = nom.info["full_thrust_n"] / nom.mass[k_pdi]
    assert full == pytest.approx(veh.initial_thrust_accel, rel=1e-12)
    # mass by the rocket equation for the applied acceleration
    dv = np.linalg.norm(nom.a_thrust_i[:-1], axis=1) * np.diff(nom.t)
    ve = veh.isp * G0
    assert nom.mass[-1] / nom.mass[0] == pytest.approx(np.exp(-np.sum(dv) / ve), rel=1e-12)
    rec = RECIPE[nom.config.name]
    assert nom.info["powered_dv_mps"] == pytest.approx(rec["powered_dv"], rel=0.01)
    if rec["mass_ratio"] is not None:  # recipe: final/initial 0.644 (powered descent)
        assert nom.info["mass_ratio_powered"] == pytest.approx(rec["mass_ratio"], rel=0.01)


def test_thrust_continuity(nom):
    """Thrust direction continuous except at the low trajectory's 200 m pitch-up; its
    magnitude steps only there and where the high vertical descent starts decelerating."""
    ev = nom.events
    k0 = _k(nom, ev["pdi"])
    a = nom.a_thrust_i[k0:]
    u = a / np.linalg.norm(a, axis=1)[:, None]
    turn = np.arccos(np.clip(np.sum(u[1:] * u[:-1], axis=1), -1.0, 1.0))
    dmag = np.abs(np.diff(np.linalg.norm(a, axis=1)))
    j_vd = _k(nom, ev["vertical_descent"]) - k0 - 1  # step into the vertical descent
    # within a phase the thrust turns by < 0.03 rad and changes by < 0.03 m/s^2 per step
    assert np.max(np.delete(turn, j_vd)) < 0.03
    if nom.config.name == "high":
        assert turn[j_vd] < math.radians(2.0)  # approach -> vertical descent
        big = np.flatnonzero(dmag > 0.03)
        # constant speed -> constant deceleration (2 m/s^2): the step holding the switch
        # gets the step-averaged profile acceleration, so the rise takes two steps
        t_dec = ev["vertical_descent"] + nom.info["vd_constant_speed_s"]
        assert len(big) == 2 and np.all(np.abs(nom.t[k0 + big + 1] - t_dec) <= 0.1 + 1e-9)
        assert np.sum(dmag[big]) == pytest.approx(nom.info["vd_deceleration_mps2"], rel=0.05)
    else:
        # recipe: gate acceleration (-5.32, +1.53) m/s^2, then vertical 1.32 m/s^2 (~59 deg)
        assert turn[j_vd] > math.radians(50.0)
        assert np.max(np.delete(dmag, j_vd)) < 0.03
        jumps = {round(j["t_s"], 1): j["jump_rad"] for j in nom.info["attitude_switches"]}
        assert jumps[round(ev["vertical_descent"], 1)] > math.radians(50.0)


# ------------------------------------------------------------------ attitude
def test_attitude_unit_norm_continuous_and_rate_consistent(nom):
    q = nom.q_i_l
    assert np.max(np.abs(np.linalg.norm(q, axis=1) - 1.0)) < 1e-12
    # continuous: no step rotates by more than 0.05 rad in 0.1 s
    steps = np.array([np.linalg.norm(rotvec_from_quat(quat_mul(q[k + 1], quat_conj(q[k]))))
                      for k in range(len(q) - 1)])
    assert np.max(steps) < 0.05
    # omega consistent with dq/dt: propagating q_k with the mean rate over the step gives
    # q_{k+1} to second order: ~1e-12 rad in coast, < 5e-5 rad in powered flight (where
    # the rate changes by up to ~0.02 rad/s^2); at the few rate kinks (open-loop start
    # 2 s before a phase end, slew ends) the central difference is first order, error
    # ~ (rate jump) dt / 4 < 1e-3 rad
    err = np.empty(len(q) - 1)
    for k in range(0, len(q) - 1):
        w = 0.5 * (nom.omega_l[k] + nom.omega_l[k + 1])
        qp = quat_propagate(q[k], w, nom.t[k + 1] - nom.t[k])
        err[k] = np.linalg.norm(rotvec_from_quat(quat_mul(q[k + 1], quat_conj(qp))))
    assert np.max(err) < 1e-3
    assert np.quantile(err, 0.999) < 5e-5
    assert np.median(err) < 1e-9
    assert np.median(steps) > 1e-5  # the check above is not vacuous


def test_attitude_conventions(nom):
    ev = nom.events
    T = np.array([quat_to_dcm(x) for x in nom.q_i_l])  # rows: body axes in inertial
    # coast well away from the slews: local level, x_l retrograde horizontal, z_l down
    k = _k(nom, 0.5 * (ev["deorbit_end"] + ev["pdi"]))
    m = lvlh_dcm(nom.r_i[k], nom.v_i[k])
    assert np.allclose(T[k, 0], -m[0], atol=1e-12)
    assert np.allclose(T[k, 1], m[1], atol=1e-12)
    assert np.allclose(T[k, 2], -m[2], atol=1e-12)
    # coast body rate: the orbital rate about +y_l (the orbit normal), magnitude |r x v| / r^2
    r, v = nom.r_i[k], nom.v_i[k]
    w_orb = np.linalg.norm(np.cross(r, v)) / np.dot(r, r)
    assert np.allclose(nom.omega_l[k], [0.0, w_orb, 0.0], atol=1e-7 * w_orb + 1e-12)
    # braking: x_l along the thrust, y_l along the orbit normal, z_l pointing down
    k = _k(nom, ev["pdi"] + 100.0)
    a = nom.a_thrust_i[k] / np.linalg.norm(nom.a_thrust_i[k])
    assert np.allclose(T[k, 0], a, atol=1e-12)
    h = np.cross(nom.r_i[k], nom.v_i[k])
    assert np.dot(T[k, 1], h / np.linalg.norm(h)) > 1.0 - 1e-9
    assert np.dot(T[k, 2], nom.r_i[k]) < 0.0
    # PDI slew ends on the thrust attitude, starts on local level
    k = _k(nom, ev["pdi"])
    assert np.allclose(T[k, 0], nom.a_thrust_i[k] / np.linalg.norm(nom.a_thrust_i[k]), atol=1e-12)
    k = _k(nom, ev["pdi"] - att.PDI_SLEW_DURATION)
    m = lvlh_dcm(nom.r_i[k], nom.v_i[k])
    assert np.allclose(T[k, 0], -m[0], atol=1e-12)
    # the thrust stays within a few degrees of x_l (the attitude blend at the high
    # vertical-descent gate); the low pitch-up blend leaves it up to ~30 deg off
    bound = 4.0 if nom.config.name == "high" else 32.0
    assert nom.info["max_thrust_attitude_offset_rad"] < math.radians(bound)


# ------------------------------------------------------------------ record and files
def test_state_at_nodes_and_hermite(nom):
    ks = np.array([3, 1000, _k(nom, nom.events["pdi"]) + 7, len(nom.t) - 40])
    s = nom.state_at(nom.t[ks])
    assert np.allclose(s.r_i, nom.r_i[ks], rtol=0, atol=1e-9)
    assert np.allclose(s.v_i, nom.v_i[ks], rtol=0, atol=1e-12)
    assert np.allclose(s.q_i_l, nom.q_i_l[ks], atol=1e-15)
    assert np.allclose(s.r_site_i, nom.r_site_i[ks], atol=1e-6)
    # midpoint against a half-step of the same dynamics (thrust held over the step)
    for k in ks:
        h = 0.5 * (nom.t[k + 1] - nom.t[k])
        r_ref, v_ref = rk4_translational(nom.r_i[k], nom.v_i[k], nom.a_thrust_i[k], h,
                                         GM_MOON, J2_MOON, R_J2_MOON)
        m = nom.state_at(nom.t[k] + h)
        assert np.linalg.norm(m.r_i - r_ref) < 1e-6
        assert np.linalg.norm(m.v_i - v_ref) < 1e-7
        assert abs(np.linalg.norm(m.q_i_l) - 1.0) < 1e-12
    with pytest.raises(ValueError):
        nom.state_at(nom.t[-1] + 1.0)


def test_csv_round_trip(tmp_path, nom):
    path = tmp_path / "sub" / "nominal.csv"
    nom.to_csv(path)
    assert [p.name for p in path.parent.iterdir()] == ["nominal.csv"]  # no temp file left
    back = NominalTrajectory.from_csv(path)
    for name in ("t", "r_i", "v_i", "a_thrust_i", "q_i_l", "omega_l", "mass", "throttle",
                 "r_site_i"):
        np.testing.assert_array_equal(getattr(back, name), getattr(nom, name))
    assert back.events == nom.events
    assert back.trn_regions == nom.trn_regions
    assert back.config == nom.config
    assert back.vehicle == nom.vehicle
    assert back.info == nom.info
    df = nom.to_frame()
    assert {"t", "r_i_x", "q_i_l_w", "mass", "throttle", "altitude", "range"} <= set(df.columns)
    assert len(df) == len(nom.t)


def test_record_is_read_only_and_cached(nom):
    with pytest.raises(ValueError):
        nom.r_i[0, 0] = 0.0
    assert ref.build_nominal((nom.config, nom.vehicle)) is nom


def test_a_pickle_planted_as_the_cache_entry_is_never_executed(tmp_path, monkeypatch,
                                                               malicious_pickle):
    """A pickle whose loading runs a command, planted as the nominal cache entry (and
    under the name of the old pickled entries), is a miss: the command never runs."""
    sc = load_scenario("high")
    cache = tmp_path / "cache"
    monkeypatch.setenv("LUNARNAV_CACHE_DIR", str(cache))
    nom, path = ref._load_disk(sc.trajectory, sc.vehicle)
    assert nom is None and path.startswith(str(cache)) and path.endswith(".npz")
    marker = tmp_path / "MARKER"
    cache.mkdir()
    for name in (path, path[:-len(".npz")] + ".pkl"):
        with open(name, "wb") as fh:
            fh.write(malicious_pickle(marker))
    assert ref._load_disk(sc.trajectory, sc.vehicle) == (None, path)
    assert not marker.exists()


def test_trn_regions_from_events():
    regs = trn_regions_from_events({"pdi": 100.0, "landing": 500.0}, 60.0)
    assert regs == {"I": (440.0, 500.0), "II": (380.0, 440.0), "III": (320.0, 380.0),
                    "IV": (260.0, 320.0), "V": (40.0, 100.0)}


def test_invalid_configuration_raises():
    traj, veh = ref.default_configs("high")
    bad = type(traj)(**{**traj.__dict__, "perilune_altitude": 30.0e3})
    with pytest.raises(ScenarioError, match="perilune_altitude"):
        ref.build_nominal((bad, veh))
    with pytest.raises(ScenarioError):
        ref.default_configs("medium")


def test_nominal_module_does_not_import_truth_sim():
    code = "import sys, trajectory.nominal; print(any(m.startswith('truth_sim') for m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


# ------------------------------------------------------------------ guidance kernels
def test_quadratic_guidance_polynomial():
    rng = np.random.default_rng(7)
    for _ in range(5):
        r, v, rt, vt, at = (rng.normal(size=3) * s for s in (1e3, 50.0, 1e3, 20.0, 1.0))
        tgo = rng.uniform(5.0, 100.0)
        j, s = ref.quadratic_coefficients(r, v, rt, vt, at, tgo)
        tau = -tgo
        # the polynomial passes through (r, v) at tau = -t_go and ends on the target
        r_p = rt + vt * tau + at * tau ** 2 / 2 + j * tau ** 3 / 6 + s * tau ** 4 / 24
        v_p = vt + at * tau + j * tau ** 2 / 2 + s * tau ** 3 / 6
        a_p = at + j * tau + s * tau ** 2 / 2
        assert np.allclose(r_p, r, rtol=0, atol=1e-8)
        assert np.allclose(v_p, v, rtol=0, atol=1e-10)
        assert np.allclose(a_p, ref.quadratic_guidance(r, v, rt, vt, at, tgo), atol=1e-11)
        for kern, args in ((ref.quadratic_guidance, (r, v, rt, vt, at, tgo)),
                           (ref.quadratic_coefficients, (r, v, rt, vt, at, tgo))):
            np.testing.assert_allclose(kern(*args), kern.py_func(*args), rtol=1e-14, atol=1e-12)


def test_kernels_match_py_func():
    traj, veh = ref.default_configs("high")
    des = ref._Design(traj, veh)
    r0, v0 = des.initial_state(des.alpha_guess)
    accel, thrust = des.burn(des.dv_guess)
    args = (r0, v0, 30000.0, accel, thrust, 4413.0, 5, 20, 0.1, GM_MOON, J2_MOON, R_J2_MOON)
    for a, b in zip(ref.deorbit_coast(*args), ref.deorbit_coast.py_func(*args)):
        np.testing.assert_allclose(a, b, rtol=1e-13, atol=1e-12)
    # a short powered flight from a point 20 km uprange of the site
    t_if = ref.moon_rotation_dcm(3000.0, OMEGA_MOON)
    up = t_if.T @ (des.rs_f / RHO_MOON)
    east = np.array([-up[1], up[0], 0.0])
    r_p = (RHO_MOON + 3000.0) * (math.cos(0.01) * up - math.sin(0.01) * east)
    v_p = 300.0 * east + np.cross([0, 0, OMEGA_MOON], r_p)
    args = (r_p, v_p, 20000.0, 3000.0, 8.0e4, 4413.0, 0.1, GM_MOON, J2_MOON, R_J2_MOON, OMEGA_MOON,
            des.t_f_g, des.rs_f, 40, 30, 20, des.target_brake * 0.1, des.target_app, 25,
            200.0, 23.0, 0.05, 1.3, 0.25, 1.0, 0.15, 1.0)
    for a, b in zip(ref.powered_descent(*args), ref.powered_descent.py_func(*args)):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-9)
    # attitude and body-rate kernels on a slice of the real nominal
    nom = ref.build_nominal((traj, veh))
    sl = slice(0, 400)
    t = nom.t[sl].copy()
    normal = np.cross(nom.r_i[sl], nom.v_i[sl])
    aargs = (t, nom.r_i[sl].copy(), nom.v_i[sl].copy(), nom.a_thrust_i[sl].copy(), normal,
             46, 300, 80, 100, np.array([350], dtype=np.int64), 20)
    for a, b in zip(att.nominal_attitude(*aargs), att.nominal_attitude.py_func(*aargs)):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12)
    q = att.nominal_attitude(*aargs)[0]
    np.testing.assert_allclose(att.body_rate_from_quat(t, q),
                               att.body_rate_from_quat.py_func(t, q), atol=1e-12)
    np.testing.assert_allclose(gravity_many(nom.r_i[sl], GM_MOON, J2_MOON, R_J2_MOON),
                               gravity_many.py_func(nom.r_i[sl], GM_MOON, J2_MOON, R_J2_MOON),
                               rtol=1e-14, atol=1e-12)
    for u in (-0.5, 0.0, 0.3, 0.5, 1.0, 2.0):
        assert att._smoothstep(u) == pytest.approx(att._smoothstep.py_func(u), abs=1e-15)
    assert att._smoothstep(0.5) == 0.5


def test_vertical_descent_profile_on_grid():
    for name, vtd_tol in (("high", 1e-12), ("low", 0.05)):
        traj, _ = ref.default_configs(name)
        n, t1, acc, vtd = ref._vertical_descent_profile(traj)
        v0 = -traj.vd_gate_velocity[1]
        s = n * ref.DT - t1
        # the profile starts at the gate and ends on the ground at the touchdown speed
        assert traj.vd_gate_altitude - v0 * t1 - v0 * s + 0.5 * acc * s * s == pytest.approx(0.0, abs=1e-9)
        assert v0 - acc * s == pytest.approx(vtd, abs=1e-12)
        assert abs(vtd - traj.touchdown_speed) <= vtd_tol
        assert abs(acc - traj.vd_deceleration) < 0.01 * traj.vd_deceleration


# ------------------------------------------------------------------ command line
def _run_cli(argv, monkeypatch, capsys):
    from lunarnav_cli import trajectory as cmd

    try:
        load_scenario("high")
    except (ScenarioError, FileNotFoundError, OSError):
        # shipped scenario files not available: serve the recipe's configurations
        def fake(name):
            traj, veh = ref.default_configs(name)
            return types.SimpleNamespace(name=name, trajectory=traj, vehicle=veh)

        monkeypatch.setattr("lunarnav.scenario.load_scenario", fake)
    parser = argparse.ArgumentParser()
    cmd.add_parser(parser.add_subparsers())
    args = parser.parse_args(argv)
    rc = args.func(args)
    return rc, capsys.readouterr().out


def test_cli_json_keys_and_files(tmp_path, monkeypatch, capsys):
    out = tmp_path / "traj"
    rc, text = _run_cli(["trajectory", "--scenario", "high", "--out", str(out), "--json"],
                        monkeypatch, capsys)
    assert rc == 0
    data = json.loads(text)
    assert set(data) == {"scenario", "events", "pdi", "vertical_descent_altitude_m",
                         "touchdown_speed_mps", "max_throttle", "trn_regions"}
    assert set(data["events"]) == {"deorbit", "pdi", "braking_end", "vertical_descent", "landing"}
    assert set(data["pdi"]) == {"altitude_m", "range_m"}
    assert set(data["trn_regions"]) == {"I", "II", "III", "IV", "V"}
    for reg in data["trn_regions"].values():
        assert set(reg) == {"start_s", "end_s", "altitude_m", "range_m"}
        assert len(reg["altitude_m"]) == 2 and len(reg["range_m"]) == 2
    assert data["scenario"] == "high"
    assert data["pdi"]["altitude_m"] == pytest.approx(17.0e3, abs=1.0)
    assert data["trn_regions"]["I"]["end_s"] == pytest.approx(data["events"]["landing"])
    assert 0.8 <= data["touchdown_speed_mps"] <= 1.2
    assert data["max_throttle"] <= 1.0
    assert (out / "nominal.csv").is_file() and (out / "altitude_range.png").stat().st_size > 1000
    assert NominalTrajectory.from_csv(out / "nominal.csv").events["landing"] == data["events"]["landing"]


def test_cli_human_summary(tmp_path, monkeypatch, capsys):
    rc, text = _run_cli(["trajectory", "--scenario", "low", "--out", str(tmp_path)],
                        monkeypatch, capsys)
    assert rc == 0
    assert "PDI" in text and "touchdown" in text and "TRN V" in text
    with pytest.raises(json.JSONDecodeError):
        json.loads(text)


@pytest.mark.parametrize("name", ["high", "low"])
def test_default_configs_match_shipped_scenarios(name):
    try:
        sc = load_scenario(name)
    except (ScenarioError, FileNotFoundError, OSError):
        pytest.skip("shipped scenario files not available")
    assert (sc.trajectory, sc.vehicle) == ref.default_configs(name)


def test_nominal_disk_cache_roundtrip_and_corruption(tmp_path, monkeypatch):
    """A flown nominal is stored on disk and loaded back identical; a damaged entry is
    rebuilt; an empty LUNARNAV_CACHE_DIR disables the disk cache."""
    import os

    from trajectory import design as ref

    monkeypatch.setenv("LUNARNAV_CACHE_DIR", str(tmp_path))
    cfg = ref.default_configs("low")
    ref._build_cached.cache_clear()
    first = ref.build_nominal(cfg)
    files = list(tmp_path.glob("nominal-*.npz"))
    assert len(files) == 1
    ref._build_cached.cache_clear()
    again = ref.build_nominal(cfg)
    assert again is not first
    for name in ("t", "r_i", "v_i", "a_thrust_i", "q_i_l", "omega_l", "mass", "throttle"):
        assert np.array_equal(getattr(again, name), getattr(first, name))
    assert again.events == first.events
    files[0].write_bytes(b"not a nominal record")
    ref._build_cached.cache_clear()
    rebuilt = ref.build_nominal(cfg)
    assert np.array_equal(rebuilt.r_i, first.r_i)
    assert files[0].stat().st_size > 1000
    monkeypatch.setenv("LUNARNAV_CACHE_DIR", "")
    for f in tmp_path.iterdir():
        os.unlink(f)
    ref._build_cached.cache_clear()
    ref.build_nominal(cfg)
    assert list(tmp_path.iterdir()) == []
    ref._build_cached.cache_clear()
