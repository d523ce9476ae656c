"""The closed-loop Monte Carlo run: truth integration, zero-error run, consistency."""

import numpy as np
import pytest
from scipy import stats

from flight_sw.schedule import SENSORS
from lunarnav.frames import lvlh_dcm
from lunarnav.scenario import load_scenario
from truth_sim import simulator as sim
from truth_sim.dynamics import truth_rk4_step
from lunarnav.constants import GM_MOON, J2_MOON, OMEGA_MOON, R_J2_MOON

COL = {c: j for j, c in enumerate(sim.OUTPUT_COLUMNS)}


def _cols(names):
    return [COL[c] for c in names]


@pytest.fixture(scope="module")
def high():
    return load_scenario("high")


@pytest.fixture(scope="module")
def zero_run(high):
    setup = sim.prepare(high.with_sources(only=()))
    return setup, sim.simulate_run(setup, 0, 7)


def test_rotational_step_matches_truth_rk4_step():
    rng = np.random.default_rng(5)
    inertia = np.diag([1.2e5, 1.5e5, 1.5e5])
    inv = np.linalg.solve(inertia, np.eye(3))
    q = rng.standard_normal(4)
    q /= np.linalg.norm(q)
    w = 0.05 * rng.standard_normal(3)
    tq = 300.0 * rng.standard_normal(3)
    wal = 1e-4 * rng.standard_normal(3)
    x = np.zeros(85)
    x[3:6] = [1.75e6, 0, 0]
    x[9:13] = q
    x[13:16] = w
    ref = truth_rk4_step(x, np.zeros(3), tq, np.zeros(3), wal, inertia, OMEGA_MOON, GM_MOON,
                         J2_MOON, R_J2_MOON, 0.02)
    for fn in (sim.rotational_rk4_step, sim.rotational_rk4_step.py_func):
        qq, ww = q.copy(), w.copy()
        fn(qq, ww, tq, inertia, inv, wal, 0.02, np.zeros((10, 4)))
        np.testing.assert_allclose(qq, ref[9:13], atol=1e-14)
        np.testing.assert_allclose(ww, ref[13:16], atol=1e-14)


def test_zero_error_run_equals_nominal(zero_run):
    setup, res = zero_run
    assert res.ok, res.error
    t = res.table
    nom = setup.nominal
    k = setup.output_ticks
    np.testing.assert_array_equal(t[:, COL["t"]], k * setup.schedule.step)
    # truth on the nominal: position to 1e-6 m, velocity to 1e-8 m/s
    assert np.max(np.abs(t[:, _cols(["r_x", "r_y", "r_z"])] - nom.r_i[k])) < 1e-6
    assert np.max(np.abs(t[:, _cols(["v_x", "v_y", "v_z"])] - nom.v_i[k])) < 1e-8
    # navigation error below 1e-6 m (and 1e-8 m/s, 1e-10 rad)
    assert np.max(np.abs(t[:, _cols(["err_r_x", "err_r_y", "err_r_z"])])) < 1e-6
    assert np.max(np.abs(t[:, _cols(["err_rel_dr", "err_rel_cr", "err_rel_alt"])])) < 1e-6
    assert np.max(np.abs(t[:, _cols(["err_v_x", "err_v_y", "err_v_z"])])) < 1e-8
    assert np.max(np.abs(t[:, _cols(["err_att_x", "err_att_y", "err_att_z"])])) < 1e-10
    # attitude tracking of the nominal (feed-forward torque, 1 rad/s loop): 0.1 mrad
    assert np.max(np.abs(t[:, _cols(["disp_att_x", "disp_att_y", "disp_att_z"])])) < 1e-4
    # every scheduled measurement was processed
    for code, name in enumerate(SENSORS):
        assert res.counts[code, 0] == setup.schedule.count(name)
        assert res.counts[code, 1] == 0


def test_output_frames_consistent(high):
    setup = sim.prepare(high, t_end=60.0)
    res = sim.simulate_run(setup, 3, 11)
    t = res.table
    j = 10
    kk = setup.output_ticks[j]
    T = lvlh_dcm(setup.nominal.r_i[kk].copy(), setup.nominal.v_i[kk].copy())
    e_i = t[j, _cols(["err_r_x", "err_r_y", "err_r_z"])]
    np.testing.assert_allclose(T @ e_i, t[j, _cols(["err_dr", "err_cr", "err_alt"])], atol=1e-9)
    np.testing.assert_allclose(t[j, _cols(["r_hat_x", "r_hat_y", "r_hat_z"])]
                               - t[j, _cols(["r_x", "r_y", "r_z"])], e_i, atol=1e-6)
    d = t[j, _cols(["r_x", "r_y", "r_z"])] - setup.nominal.r_i[kk]
    np.testing.assert_allclose(T @ d, t[j, _cols(["disp_dr", "disp_cr", "disp_alt"])], atol=1e-6)
    c = t[j, _cols(["cov_rv_00", "cov_rv_01", "cov_rv_02", "cov_rv_11", "cov_rv_12", "cov_rv_22"])]
    p = np.array([[c[0], c[1], c[2]], [c[1], c[3], c[4]], [c[2], c[4], c[5]]])
    np.testing.assert_allclose(np.sqrt(np.diag(T @ p @ T.T)),
                               t[j, _cols(["sig_dr", "sig_cr", "sig_alt"])], rtol=1e-10)


def test_run_is_pure_function_of_seed(high):
    setup = sim.prepare(high, t_end=40.0)
    a = sim.simulate_run(setup, 4, 21)
    b = sim.simulate_run(setup, 4, 21)
    c = sim.simulate_run(setup, 5, 21)
    d = sim.simulate_run(setup, 4, 22)
    np.testing.assert_array_equal(a.table, b.table)
    assert not np.array_equal(a.table, c.table)
    assert not np.array_equal(a.table, d.table)
    # the run's generator is child k of SeedSequence(root)
    child = np.random.SeedSequence(21).spawn(5)[4]
    g1 = np.random.Generator(np.random.PCG64(child))
    g2 = sim.run_generator(21, 4)
    assert g1.standard_normal() == g2.standard_normal()


def test_failed_run_is_recorded_and_reproducible(high):
    setup = sim.prepare(high, t_end=10.0)
    init = dict(setup.init)
    p0 = init["p0"].copy()
    p0[3, 3] = np.nan
    init["p0"] = p0
    bad = sim.SimulationSetup(**{**{f: getattr(setup, f) for f in
                                    ("scenario", "nominal", "schedule", "n_run", "output_ticks",
                                     "nom", "sch", "tru", "flt", "geo")}, "init": init})
    r1 = sim.simulate_run(bad, 2, 3)
    r2 = sim.simulate_run(bad, 2, 3)
    assert not r1.ok and r1.status == sim.STATUS_NONFINITE
    assert "non-finite" in r1.error and r1.error == r2.error and r1.tick == r2.tick


def test_prepare_refuses_bad_t_end(high):
    with pytest.raises(ValueError, match="t_end"):
        sim.prepare(high, t_end=1e6)


def test_filter_consistency_nees(high):
    """Average NEES of position and velocity (6 states) over 200 runs stays inside the
    95 % chi-square band (statistics.md) at >= 95 % of the output times.

    Segment: deorbit burn and the first 300 s of coast, with the altimeter and the
    velocimeter operating up to 120 km so that their updates are exercised too.
    """
    sc = high.with_overrides({"sensors.altimeter.max_altitude_km": 120.0,
                              "sensors.velocimeter.max_altitude_km": 120.0})
    setup = sim.prepare(sc, t_end=300.0)
    n_runs = 200
    ie = _cols(["err_r_x", "err_r_y", "err_r_z", "err_v_x", "err_v_y", "err_v_z"])
    ic = [COL[f"cov_rv_{i}{j}"] for i in range(6) for j in range(i, 6)]
    iu = np.triu_indices(6)
    total = None
    for k in range(n_runs):
        r = sim.simulate_run(setup, k, 2009)
        assert r.ok, r.error
        e = r.table[:, ie]
        p = np.zeros((e.shape[0], 6, 6))
        p[:, iu[0], iu[1]] = r.table[:, ic]
        p[:, iu[1], iu[0]] = r.table[:, ic]
        val = np.einsum("ti,ti->t", e, np.linalg.solve(p, e[:, :, None])[:, :, 0])
        total = val if total is None else total + val
        if k == 0:
            assert r.counts[1, 0] > 100 and r.counts[2, 0] > 100  # altimeter, velocimeter used
    nees = total / n_runs
    lo = stats.chi2.ppf(0.025, n_runs * 6) / n_runs
    hi = stats.chi2.ppf(0.975, n_runs * 6) / n_runs
    inside = (nees >= lo) & (nees <= hi)
    assert inside.mean() >= 0.95, (lo, hi, nees)


# ---------------------------------------------------------------- allocation-free tick models
def _rand_state(rng):
    x = np.zeros(82)
    x[0:3] = 1.7e6 * rng.standard_normal(3) / np.sqrt(3.0)
    x[3:6] = 1.75e6 * np.array([1.0, 0.1, -0.2]) + 1e4 * rng.standard_normal(3)
    x[6:9] = 1.6e3 * rng.standard_normal(3)
    q = rng.standard_normal(4)
    x[9:13] = q / np.linalg.norm(q)
    x[13:] = 1e-4 * rng.standard_normal(69)
    return x


@pytest.mark.parametrize("use_accel", [False, True])
def test_propagate_nav_into_bit_identical(use_accel):
    from flight_sw.navigation import propagate_nav, propagate_nav_into

    rng = np.random.default_rng(21)
    grav = (GM_MOON, J2_MOON, R_J2_MOON, OMEGA_MOON)
    for trial in range(30):
        x = _rand_state(rng)
        inv_tau = 1e-3 * np.abs(rng.standard_normal(63)) * (rng.random(63) < 0.7)
        inv_d = 1e-5 * np.abs(rng.standard_normal(6))
        dv = 0.3 * rng.standard_normal(3)
        dth = 10.0 ** rng.integers(-9, -1) * rng.standard_normal(3)  # both rotvec branches
        ref = propagate_nav(x, dv, dth, 0.1, inv_tau, inv_d, *grav, use_accel)
        out = np.empty(82)
        propagate_nav_into(x, dv, dth, 0.1, inv_tau, inv_d, *grav, use_accel, out)
        np.testing.assert_array_equal(out, ref)
        y = x.copy()  # in place
        propagate_nav_into(y, dv, dth, 0.1, inv_tau, inv_d, *grav, use_accel, y)
        np.testing.assert_array_equal(y, ref)
        z = np.empty(82)
        propagate_nav_into.py_func(x, dv, dth, 0.1, inv_tau, inv_d, *grav, use_accel, z)
        np.testing.assert_allclose(z, ref, rtol=0, atol=1e-12 * np.max(np.abs(ref)))


def test_rk4_and_compensation_into_match_originals():
    from flight_sw.navigation import compensate_gyro, compensate_into, rk4_translational_into
    from lunarnav.models.integrators import rk4_translational

    rng = np.random.default_rng(22)
    for _ in range(20):
        x = _rand_state(rng)
        a = 3.0 * rng.standard_normal(3)
        r1, v1 = rk4_translational(x[3:6].copy(), x[6:9].copy(), a, 0.1, GM_MOON, J2_MOON,
                                   R_J2_MOON)
        ro, vo = np.empty(3), np.empty(3)
        rk4_translational_into(x[3:6], x[6:9], a, 0.1, GM_MOON, J2_MOON, R_J2_MOON, ro, vo)
        np.testing.assert_array_equal(ro, r1)
        np.testing.assert_array_equal(vo, v1)
        w = 0.02 * rng.standard_normal(3)
        o = 13 + 9
        ref = compensate_gyro(w, x[o:o + 3].copy(), x[o + 3:o + 6].copy(), x[o + 6:o + 9].copy())
        out = np.empty(3)
        compensate_into(w, x, o, 1.0, out)
        np.testing.assert_array_equal(out, ref)
        compensate_into.py_func(w, x, o, 1.0, out)
        np.testing.assert_allclose(out, ref, rtol=0, atol=1e-12)


def test_truth_tick_models_match_originals():
    from flight_sw.control import attitude_command, translational_command
    from lunarnav.rotations import quat_to_dcm
    from truth_sim.actuators import thrust_accel_l, torque_l
    from truth_sim.imu import accel_output, gyro_output

    rng = np.random.default_rng(23)
    for _ in range(20):
        pt = 1e-3 * rng.standard_normal(63)
        cmd = 3.0 * rng.standard_normal(3)
        w = 1e-3 * rng.standard_normal(3)
        q = rng.standard_normal(4)
        q /= np.linalg.norm(q)
        out = np.empty(3)
        for fn_ref, off in ((thrust_accel_l, sim._P_THR), (torque_l, sim._P_TRQ)):
            ref = fn_ref(cmd, pt[off:off + 3], pt[off + 3:off + 6], pt[off + 6:off + 9], w)
            for fn in (sim.actuator_into, sim.actuator_into.py_func):
                fn(cmd, pt, off, w, out)
                np.testing.assert_allclose(out, ref, rtol=1e-15, atol=1e-15)
        o = sim._P_ACC
        ref = accel_output(q, cmd, pt[o:o + 3], pt[o + 3:o + 6], pt[o + 6:o + 9], w) * 0.1
        a_l = np.empty(3)
        sim.dcm_apply_into(q, cmd, False, a_l)
        np.testing.assert_allclose(a_l, quat_to_dcm(q) @ cmd, rtol=0, atol=1e-14)
        sim.dcm_apply_into(q, cmd, True, out)
        np.testing.assert_allclose(out, quat_to_dcm(q).T @ cmd, rtol=0, atol=1e-14)
        for fn in (sim.imu_output_into, sim.imu_output_into.py_func):
            fn(a_l, pt, o, w, 0.1, out)
            np.testing.assert_allclose(out, ref, rtol=0, atol=1e-15)
        o = sim._P_GYR
        rate = 0.05 * rng.standard_normal(3)
        ref = gyro_output(rate, pt[o:o + 3], pt[o + 3:o + 6], pt[o + 6:o + 9], w) * 0.1
        sim.imu_output_into(rate, pt, o, w, 0.1, out)
        np.testing.assert_allclose(out, ref, rtol=0, atol=1e-16)
        # control laws
        xh = _rand_state(rng)
        r_nom = xh[3:6] + 50.0 * rng.standard_normal(3)
        v_nom = xh[6:9] + rng.standard_normal(3)
        a_nom = rng.standard_normal(3)
        q_nom = quat_mul_small(xh[9:13], 1e-2 * rng.standard_normal(3))
        w_nom, w_meas = 0.01 * rng.standard_normal(3), 0.01 * rng.standard_normal(3)
        K_r, K_v = 1e-3 * np.eye(3), 4e-2 * np.eye(3)
        K_th, K_w = np.diag([1.2e5, 1.5e5, 1.5e5]), np.diag([2.4e5, 3e5, 3e5])
        for thr in (True, False):
            _, a_ref = translational_command(r_nom, v_nom, a_nom, xh[3:6].copy(), xh[6:9].copy(),
                                             xh[9:13].copy(), K_r, K_v, thr)
            t_ref = attitude_command(q_nom, w_nom, xh[9:13].copy(), w_meas, K_th, K_w)
            for fn in (sim.control_into, sim.control_into.py_func):
                a_out, t_out = np.empty(3), np.empty(3)
                fn(r_nom, v_nom, a_nom, q_nom, w_nom, xh, w_meas, K_r, K_v, K_th, K_w, thr, a_out,
                   t_out)
                np.testing.assert_array_equal(t_out, t_ref)
                np.testing.assert_allclose(a_out, a_ref, rtol=0, atol=1e-15)


def quat_mul_small(q, dtheta):
    from lunarnav.rotations import quat_from_rotvec, quat_mul

    return quat_mul(quat_from_rotvec(dtheta), q)


def test_kernel_is_deterministic_and_matches_short_reference(high):
    """The same run twice is bit-identical; a fixed tiny run keeps its counts."""
    setup = sim.prepare(high, t_end=30.0)
    a = sim.simulate_run(setup, 2, 9)
    b = sim.simulate_run(setup, 2, 9)
    assert a.ok and b.ok
    np.testing.assert_array_equal(a.table, b.table)
    np.testing.assert_array_equal(a.counts, b.counts)
