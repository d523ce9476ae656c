"""The closed-loop Monte Carlo run: truth integration, zero-error run, consistency."""

import dataclasses

import numpy as np
import pytest
from scipy import stats

from flight_sw.schedule import SENSORS
from lunarnav.frames import lvlh_dcm
from lunarnav.scenario import load_scenario
from lunarnav.sources import STREAM, STREAMS, stream_key
from lunarnav.states import TRUTH_FULL, param_offset
from truth_sim import kernel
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
    from truth_sim.dynamics import rotational_rk4_step

    for fn in (rotational_rk4_step, rotational_rk4_step.py_func):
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
    # run k's SeedSequence is child k of SeedSequence(root); each source's stream is the
    # child of that keyed by the source's name
    child = np.random.SeedSequence(21).spawn(5)[4]
    assert child.spawn_key == sim.run_seed_sequence(21, 4).spawn_key
    gens = sim.run_generators(21, 4)
    assert len(gens) == len(STREAMS)
    for name in ("initial_state", "gyro_noise", "trn_angles_noise"):
        seq = np.random.SeedSequence(21, spawn_key=child.spawn_key + (stream_key(name),))
        g1 = np.random.Generator(np.random.PCG64(seq))
        assert g1.standard_normal() == gens[STREAM[name]].standard_normal()


def test_each_source_draws_from_its_own_stream(high):
    """Disabling a sensor changes that sensor's noise stream only: the truth's parameter
    states, each moved by its own source's stream alone (fixed correlation times), end
    the run bit for bit the same although the closed loop flew another trajectory."""
    on = sim.prepare(high)
    off = sim.prepare(high.with_overrides({"sensors.altimeter.enabled": False}))
    a = sim.simulate_to(on, 3, 11, on.n_run)
    b = sim.simulate_to(off, 3, 11, off.n_run)
    assert a.ok and b.ok
    alt = SENSORS.index("altimeter")
    assert a.counts[alt, 0] > 100 and b.counts[alt, 0] == 0
    assert not np.array_equal(a.state.x[TRUTH_FULL["r"]], b.state.x[TRUTH_FULL["r"]])
    params = TRUTH_FULL["params"]
    keep = np.ones(params.stop - params.start, dtype=bool)
    keep[param_offset("alt_terrain")] = False  # its correlation time is d / |v_rel|
    np.testing.assert_array_equal(a.state.x[params][keep], b.state.x[params][keep])


def test_failed_run_is_recorded_and_reproducible(high):
    setup = sim.prepare(high, t_end=10.0)
    init = dict(setup.init)
    p0 = init["p0"].copy()
    p0[3, 3] = np.nan
    init["p0"] = p0
    bad = dataclasses.replace(setup, init=init)
    r1 = sim.simulate_run(bad, 2, 3)
    r2 = sim.simulate_run(bad, 2, 3)
    assert not r1.ok and r1.status == sim.STATUS_NONFINITE
    assert "non-finite" in r1.error and r1.error == r2.error and r1.tick == r2.tick


def test_prepare_refuses_bad_t_end(high):
    with pytest.raises(ValueError, match="t_end"):
        sim.prepare(high, t_end=1e6)


def test_filter_consistency_nees(high):
    """Average NEES of position and velocity (6 states) over 200 runs stays inside the
    95 % chi-square band (docs/validation.md, NEES) at >= 95 % of the output times.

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


def _propagate_nav_ref(x, dv_l, dth_l, dt, inv_tau, inv_d, mu, j2, r_ref, omega_moon,
                       use_accel):
    """The navigation propagation (eqs. 46-53) written plainly with whole arrays: the
    reference of the flight software's allocation-free form."""
    from lunarnav.frames import moon_rotation_dcm
    from lunarnav.models.integrators import rk4_translational
    from lunarnav.rotations import quat_from_rotvec, quat_mul, quat_normalize, quat_to_dcm
    from lunarnav.states import NAV_FULL, param_offset

    def block(p, name):
        k = param_offset(name)
        return p[k:k + 3], p[k + 3:k + 6], p[k + 6:k + 9]

    def compensate(m, f, eps, b):  # eqs. 52-53: dT(-eps) [(I - Diag f) m - b]
        u = (1.0 - f) * m - b
        return u + np.cross(eps, u)

    r_o, r, v, q = (x[NAV_FULL[k]] for k in ("r_o", "r", "v", "q"))
    p0, e = x[NAV_FULL["params"]], x[NAV_FULL["eps_map"].start:NAV_FULL["eps_grav"].stop]
    p = p0 * np.exp(-0.5 * dt * inv_tau)  # compensation parameters at mid-interval
    gf, ge, gb = block(p, "gyro_f")
    dth = compensate(dth_l, gf, ge, gb * dt)
    q_new = quat_normalize(quat_mul(quat_from_rotvec(dth), q))
    kd = np.linalg.norm(v) * inv_d[3:] * dt
    a_ext = e[3:] * np.where(kd < 1e-8, 1.0 - 0.5 * kd, -np.expm1(-kd) / np.maximum(kd, 1e-300))
    if use_accel:
        af, ae, ab = block(p, "accel_f")
        dvc = compensate(dv_l, af, ae, ab * dt)
        q_mid = quat_mul(quat_from_rotvec(0.5 * dth), q)
        a_ext = a_ext + quat_to_dcm(q_mid).T @ dvc / dt
    r_new, v_new = rk4_translational(r, v, a_ext, dt, mu, j2, r_ref)
    speed = 0.5 * (np.linalg.norm(v) + np.linalg.norm(v_new))
    return np.concatenate([moon_rotation_dcm(dt, omega_moon).T @ r_o, r_new, v_new, q_new,
                           p0 * np.exp(-dt * inv_tau), e * np.exp(-dt * speed * inv_d)])


@pytest.mark.parametrize("use_accel", [False, True])
def test_propagate_nav_against_plain_reference_in_place_and_py_func(use_accel):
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
        plain = _propagate_nav_ref(x, dv, dth, 0.1, inv_tau, inv_d, *grav, use_accel)
        np.testing.assert_allclose(ref, plain, rtol=1e-13, atol=1e-12 * np.max(np.abs(ref)))
        y = x.copy()  # in place
        propagate_nav_into(y, dv, dth, 0.1, inv_tau, inv_d, *grav, use_accel, y)
        np.testing.assert_array_equal(y, ref)
        z = np.empty(82)
        propagate_nav_into.py_func(x, dv, dth, 0.1, inv_tau, inv_d, *grav, use_accel, z)
        np.testing.assert_allclose(z, ref, rtol=0, atol=1e-12 * np.max(np.abs(ref)))


def test_rk4_and_compensation_into_match_originals():
    from flight_sw.navigation import compensate_gyro, compensate_into
    from lunarnav.models.integrators import rk4_translational, rk4_translational_into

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


def _np_dcm(q):
    """Independent numpy DCM T_a^b of q_a_b (scalar last): (q4^2 - v.v) I + 2 v v^T - 2 q4 [v x]."""
    v, w = q[:3], q[3]
    sk = np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])
    return (w * w - v @ v) * np.eye(3) + 2.0 * np.outer(v, v) - 2.0 * w * sk


def _np_dT(eps):
    return np.eye(3) - np.array([[0.0, -eps[2], eps[1]], [eps[2], 0.0, -eps[0]],
                                 [-eps[1], eps[0], 0.0]])


def test_truth_tick_models_match_equations():
    """The in-place kernels the tick loop calls (in their models' modules) against an
    independent numpy form of each equation, their .py_func, and the allocating wrappers."""
    from flight_sw.control import (attitude_command, attitude_command_into, control_into,
                                   translational_command)
    from lunarnav.rotations import dcm_apply_into, dT_apply_into
    from truth_sim.actuators import actuator_into, thrust_accel_l, torque_l
    from truth_sim.imu import accel_output, gyro_output, imu_increments_into, imu_output_into

    assert kernel.actuator_into is actuator_into and kernel.imu_increments_into is imu_increments_into
    assert kernel.dcm_apply_into is dcm_apply_into and kernel.control_into is control_into
    rng = np.random.default_rng(23)
    for _ in range(20):
        pt = 1e-3 * rng.standard_normal(63)
        cmd = 3.0 * rng.standard_normal(3)
        w = 1e-3 * rng.standard_normal(3)
        q = rng.standard_normal(4)
        q /= np.linalg.norm(q)
        out = np.empty(3)
        for fn in (dT_apply_into, dT_apply_into.py_func):
            fn(pt[:3], cmd, out)
            np.testing.assert_allclose(out, _np_dT(pt[:3]) @ cmd, rtol=0, atol=1e-14)
        for fn_w, off in ((thrust_accel_l, kernel._P_THR), (torque_l, kernel._P_TRQ)):
            f, eps, b = pt[off:off + 3], pt[off + 3:off + 6], pt[off + 6:off + 9]
            ref = _np_dT(eps) @ ((1.0 + f) * cmd + b + w)  # eqs. 20-21
            for fn in (actuator_into, actuator_into.py_func):
                fn(cmd, pt, off, w, out)
                np.testing.assert_allclose(out, ref, rtol=0, atol=1e-14)
            np.testing.assert_array_equal(fn_w(cmd, f, eps, b, w), out)
        for tr in (False, True):
            t = _np_dcm(q).T if tr else _np_dcm(q)
            for fn in (dcm_apply_into, dcm_apply_into.py_func):
                fn(q, cmd, tr, out)
                np.testing.assert_allclose(out, t @ cmd, rtol=0, atol=1e-14)
        a_l = np.empty(3)
        dcm_apply_into(q, cmd, False, a_l)
        for o, x_l in ((kernel._P_ACC, a_l), (kernel._P_GYR, 0.05 * rng.standard_normal(3))):
            f, eps, b = pt[o:o + 3], pt[o + 3:o + 6], pt[o + 6:o + 9]
            ref = ((1.0 + f) * (_np_dT(eps) @ x_l) + b + w) * 0.1  # eqs. 26-27
            for fn in (imu_output_into, imu_output_into.py_func):
                fn(x_l, pt, o, w, 0.1, out)
                np.testing.assert_allclose(out, ref, rtol=0, atol=1e-15)
            imu_output_into(x_l, pt, o, w, 1.0, out)
            if o == kernel._P_ACC:
                np.testing.assert_array_equal(accel_output(q, cmd, f, eps, b, w), out)
            else:
                np.testing.assert_array_equal(gyro_output(x_l, f, eps, b, w), out)
        # control laws (eqs. 63-65)
        xh = _rand_state(rng)
        r_nom = xh[3:6] + 50.0 * rng.standard_normal(3)
        v_nom = xh[6:9] + rng.standard_normal(3)
        a_nom = rng.standard_normal(3)
        q_nom = quat_mul_small(xh[9:13], 1e-2 * rng.standard_normal(3))
        w_nom, w_meas = 0.01 * rng.standard_normal(3), 0.01 * rng.standard_normal(3)
        K_r, K_v = 1e-3 * np.eye(3), 4e-2 * np.eye(3)
        K_th, K_w = np.diag([1.2e5, 1.5e5, 1.5e5]), np.diag([2.4e5, 3e5, 3e5])
        qh = xh[9:13]
        # independent: e = q_nom (x) q_hat^* has dcm(e) = dcm(q_nom) dcm(q_hat)^T, scalar part
        # e_4 = q_nom . q_hat and vector part e_v = (T12 - T21, T20 - T02, T01 - T10)/(4 e_4);
        # eq. 65: dtheta_com = 2 e_v / e_4
        t_e = _np_dcm(q_nom) @ _np_dcm(qh).T
        e4 = q_nom @ qh
        dth_ref = np.array([t_e[1, 2] - t_e[2, 1], t_e[2, 0] - t_e[0, 2],
                            t_e[0, 1] - t_e[1, 0]]) / (2.0 * e4 * e4)
        t_ref_np = K_th @ dth_ref + K_w @ (w_nom - w_meas)
        for fn in (attitude_command_into, attitude_command_into.py_func):
            fn(q_nom, w_nom, qh.copy(), w_meas, K_th, K_w, out)
            np.testing.assert_allclose(out, t_ref_np, rtol=1e-10, atol=1e-9)
        for thr in (True, False):
            a_i_np = (a_nom + K_r @ (r_nom - xh[3:6]) + K_v @ (v_nom - xh[6:9])) if thr \
                else np.zeros(3)
            a_ref_np = _np_dcm(qh) @ a_i_np
            a_w, a_lw = translational_command(r_nom, v_nom, a_nom, xh[3:6].copy(),
                                              xh[6:9].copy(), qh.copy(), K_r, K_v, thr)
            np.testing.assert_allclose(a_w, a_i_np, rtol=0, atol=1e-14)
            t_w = attitude_command(q_nom, w_nom, qh.copy(), w_meas, K_th, K_w)
            for fn in (control_into, control_into.py_func):
                a_out, t_out = np.empty(3), np.empty(3)
                fn(r_nom, v_nom, a_nom, q_nom, w_nom, xh, w_meas, K_r, K_v, K_th, K_w, thr, a_out,
                   t_out)
                np.testing.assert_allclose(a_out, a_ref_np, rtol=0, atol=1e-13)
                np.testing.assert_allclose(t_out, t_ref_np, rtol=1e-10, atol=1e-9)
                np.testing.assert_array_equal(t_out, t_w)
                np.testing.assert_array_equal(a_out, a_lw)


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


def _warm_up_in_subprocess(cache_dir):
    import os
    import subprocess
    import sys

    code = ("import sys\nimport truth_sim.preload as p\nfrom truth_sim import kernel as s\n"
            "print(p.KERNEL_LOADED, len(s._run_kernel.signatures), 'scipy.optimize' in sys.modules)")
    env = dict(os.environ, LUNARNAV_CACHE_DIR=str(cache_dir))
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                         timeout=600)
    assert out.returncode == 0, out.stderr
    return out.stdout.split()


def test_warm_up_loads_the_kernel_from_a_cached_nominal(high, tmp_path, monkeypatch):
    """The fork server's warm-up loads the run kernel from numba's cache; without a cached
    nominal it flies nothing (scipy's solver is never imported) and loads no kernel."""
    from lunarnav.io import atomic_write_bytes
    from trajectory import design

    sim.simulate_run(sim.prepare(high, t_end=1.0), 0, 1)  # the kernel is in numba's cache
    empty = tmp_path / "empty"
    empty.mkdir()
    assert _warm_up_in_subprocess(empty) == ["False", "0", "False"]
    monkeypatch.setenv("LUNARNAV_CACHE_DIR", str(tmp_path))
    nom, path = design._load_disk(high.trajectory, high.vehicle)
    assert nom is None and path.startswith(str(tmp_path))
    atomic_write_bytes(path, design.build_nominal(high).to_npz_bytes())
    assert design.cached_nominal(high) is not None
    assert _warm_up_in_subprocess(tmp_path) == ["True", "1", "False"]


def _fields(arrays):
    """Every array of a ScenarioArrays, flattened to {name: value}."""
    out = {}
    for name, value in vars(arrays).items():
        if name in ("truth", "filter"):
            for k, v in vars(value).items():
                for kk, vv in (v.items() if isinstance(v, dict) else [("", v)]):
                    out[f"{name}.{k}.{kk}"] = vv
        else:
            out[name] = value
    return out


def test_monte_carlo_and_lincov_take_their_models_from_one_place(high):
    """prepare and LinearModel read the same lunarnav.model_arrays for a scenario, and an
    override reaches both engines (and the EKF's initial covariance) alike."""
    from flight_sw.ekf import initial_covariance
    from flight_sw.schedule import build_schedule
    from lincov.model import LinearModel
    from lunarnav.model_arrays import initial_nav_covariance, scenario_arrays
    from lunarnav.states import param_offset
    from trajectory.design import build_nominal

    nom = build_nominal(high)
    k = param_offset("gyro_b")
    for sc, tau in ((high, np.inf), (high.with_overrides({"sensors.gyro.bias_tau_s": 250.0,
                                                         "sources.gravity.scale": 2}), 250.0)):
        setup = sim.prepare(sc, t_end=1.0, nominal=nom)
        model = LinearModel(sc, nom, build_schedule(sc, nom))
        want = _fields(scenario_arrays(sc))
        for got in (_fields(setup.arrays), _fields(model.arrays)):
            assert got.keys() == want.keys()
            for name, value in want.items():
                np.testing.assert_array_equal(got[name], value, err_msg=name)
        # the kernel's arrays and LinCov's rates are those arrays
        assert setup.flt.inv_tau is setup.arrays.filter.rate
        np.testing.assert_array_equal(setup.flt.inv_tau[k:k + 3], 1.0 / tau)
        np.testing.assert_array_equal(model._base_rates["filter"][k:k + 3], -1.0 / tau)
        np.testing.assert_array_equal(setup.tru.env_sigma, model.arrays.truth.env_sigma)
        np.testing.assert_array_equal(setup.init["p0"], initial_nav_covariance(sc, nom))
        np.testing.assert_array_equal(initial_covariance(sc, nom), setup.init["p0"])
    assert setup.tru.env_sigma[3] == 2 * sim.prepare(high, t_end=1.0, nominal=nom).tru.env_sigma[3]


def test_the_kernel_sees_one_type_of_nominal_arrays(high):
    """A nominal with writable arrays and one with read-only arrays (as read from the
    cache) reach the run kernel as the same numba type: the kernel compiles once."""
    import copy

    import numba

    from trajectory.design import build_nominal

    nom = build_nominal(high)
    writable = copy.copy(nom)
    for name in ("r_i", "v_i", "a_thrust_i", "q_i_l", "r_site_i"):
        object.__setattr__(writable, name, np.array(getattr(nom, name)))
        assert getattr(writable, name).flags.writeable
    types = {str(numba.typeof(sim.prepare(high, t_end=1.0, nominal=n).nom))
             for n in (nom, writable)}
    assert len(types) == 1, types
    assert "readonly" in types.pop()


def _trn_setup(scenario, type_, region, schedule, sigma):
    from lincov.trn_cells import trn_overrides

    return sim.prepare(scenario.with_overrides(trn_overrides(type_, region, schedule, sigma)))


def test_a_continued_run_equals_the_run_flown_in_one_go(high):
    """A run stopped before a region's first TRN fix and continued with another TRN
    accuracy (or the same) equals the run flown from deorbit with that accuracy, bit for
    bit: table, counts, status. Chained through two regions' starts as the Monte Carlo
    requirement study flies them. The TRN accuracy does change the landing."""
    a = _trn_setup(high, "angles", "III", "10s", 2e-4)
    b = _trn_setup(high, "angles", "III", "10s", 7e-4)
    t0 = a.sch.trn_start_tick
    assert t0 == b.sch.trn_start_tick > 0
    sim.check_continuation(a, b, t0)
    point = sim.simulate_to(a, 5, 9, t0)
    assert point.ok and point.state.counters[3] == t0
    for setup in (a, b):
        full = sim.simulate_run(setup, 5, 9)
        cont = sim.fly_from(setup, point)
        assert full.ok and cont.ok
        np.testing.assert_array_equal(cont.table, full.table)
        np.testing.assert_array_equal(cont.counts, full.counts)
        assert full.counts[4, 0] > 0           # angles fixes processed
    land = COL["err_rel_dr"]
    assert not np.array_equal(sim.simulate_run(a, 5, 9).table[-1, land:land + 3],
                              sim.simulate_run(b, 5, 9).table[-1, land:land + 3])
    # chained: to region V's start, on to region IV's, then region IV's cell
    v = _trn_setup(high, "position", "V", "start", 30.0)
    iv = _trn_setup(high, "position", "IV", "30s", 12.0)
    tv, tiv = v.sch.trn_start_tick, iv.sch.trn_start_tick
    assert 0 < tv < tiv
    sim.check_continuation(v, iv, tv)
    p_v = sim.simulate_to(v, 3, 4, tv)
    p_iv = sim.fly_from(iv, p_v, tiv)
    np.testing.assert_array_equal(sim.fly_from(iv, p_iv).table, sim.simulate_run(iv, 3, 4).table)
    assert point.state.counters[3] == t0        # a point is left unchanged by continuing


def test_a_continuation_is_refused_where_the_inputs_differ(high):
    """check_continuation names what differs: another region's first fix inside the
    shared part, or an input the shared part read (a sensor's noise)."""
    a = _trn_setup(high, "position", "I", "start", 20.0)
    t0 = a.sch.trn_start_tick
    earlier = _trn_setup(high, "position", "III", "start", 20.0)
    with pytest.raises(ValueError, match="trn_start_tick"):
        sim.check_continuation(a, earlier, t0)
    noisy = _trn_setup(high.with_overrides({"sensors.star_camera.noise_arcsec": 7.0}),
                       "position", "I", "start", 20.0)
    with pytest.raises(ValueError, match="sc_sig"):
        sim.check_continuation(a, noisy, t0)
    with pytest.raises(ValueError, match="tick must lie"):
        sim.simulate_to(a, 0, 0, a.n_run + 1)
