"""Flight-side models: IMU compensation, navigation Jacobian and propagation, star
camera, control laws (eqs. 46-65, Appendix B)."""

import numpy as np
import pytest

import flight_sw as fsw
from flight_sw import control, navigation, starcam
from lunarnav.constants import GM_MOON, J2_MOON, OMEGA_MOON, R_J2_MOON, RHO_MOON
from lunarnav.models import measurements as ms
from lunarnav.rotations import (attitude_error, dcm_from_rotvec, dcm_to_quat, dq_small,
                                quat_conj, quat_mul, quat_normalize, quat_to_dcm)
from lunarnav.states import NAV, NAV_FULL, param_offset

SEEDS = (3, 11, 404)
REL = 1e-6
GRAV = (GM_MOON, J2_MOON, R_J2_MOON)


def _skew(v):
    return np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])


def _quat(t):
    return dcm_to_quat(np.ascontiguousarray(t))


def _pslice(name):
    o = param_offset(name)
    s = NAV[name]
    return slice(NAV_FULL["params"].start + o, NAV_FULL["params"].start + o + s.stop - s.start)


def make_nav(seed, p_scale=1e-3):
    """Random navigation state near a powered-descent condition, random IMU outputs."""
    rng = np.random.default_rng(seed)
    x = np.zeros(NAV_FULL["eps_grav"].stop)
    u = rng.normal(size=3)
    u /= np.linalg.norm(u)
    x[NAV_FULL["r_o"]] = RHO_MOON * u
    r = (RHO_MOON + rng.uniform(2e3, 20e3)) * dcm_from_rotvec(rng.normal(0, 0.05, 3)) @ u
    x[NAV_FULL["r"]] = r
    x[NAV_FULL["v"]] = rng.normal(0, 900.0, 3)
    x[NAV_FULL["q"]] = _quat(dcm_from_rotvec(rng.normal(0, 1.5, 3)))
    x[NAV_FULL["params"]] = rng.normal(0, p_scale, 63)
    x[NAV_FULL["eps_map"]] = rng.normal(0, 50.0, 3)
    x[NAV_FULL["eps_grav"]] = rng.normal(0, 2e-4, 3)
    a_meas = rng.normal(0, 1.0, 3) + np.array([4.0, 0.0, 0.0])
    w_meas = rng.normal(0, 0.02, 3)
    inv_tau = np.where(rng.uniform(size=63) < 0.5, 0.0, 1.0 / rng.uniform(50, 500, 63))
    inv_d = 1.0 / rng.uniform(10.0, 400e3, 6)
    return rng, x, a_meas, w_meas, inv_tau, inv_d


# ---------------------------------------------------------------- compensation
@pytest.mark.parametrize("seed", SEEDS)
def test_compensation_inverts_imu_model(seed):
    """Compensating a value built with the IMU model (eqs. 26-27) recovers it to O(p^2)."""
    rng = np.random.default_rng(seed)
    a_true = rng.normal(0, 3.0, 3)
    f0, e0, b0 = rng.normal(size=3), rng.normal(size=3), rng.normal(size=3)
    errs = []
    for s in (1e-4, 2e-4):
        f, e, b = s * f0, s * e0, s * b0
        meas = (1.0 + f) * ((np.eye(3) - _skew(e)) @ a_true) + b
        for comp in (fsw.compensate_accel, fsw.compensate_gyro):
            got = comp(meas, f, e, b)
            err = np.linalg.norm(got - a_true)
            assert err < 20.0 * s * s * (np.linalg.norm(a_true) + 1.0)
        errs.append(np.linalg.norm(fsw.compensate_accel(meas, f, e, b) - a_true))
        # without compensation the error is first order
        assert np.linalg.norm(meas - a_true) > 50 * errs[-1]
    # second order: doubling the errors quadruples the residual
    assert 3.0 < errs[1] / errs[0] < 5.0


def _fd(fun, args, i, h):
    cols = []
    for k in range(np.size(args[i])):
        pm = []
        for s in (1.0, -1.0):
            a = [np.array(v, dtype=float, copy=True) if np.ndim(v) else v for v in args]
            a[i][k] += s * h
            pm.append(fun(*a))
        cols.append((pm[0] - pm[1]) / (2 * h))
    return np.array(cols).T


def assert_rel(a, b, rel=REL, what=""):
    err = np.linalg.norm(np.atleast_2d(a) - np.atleast_2d(b))
    ref = np.linalg.norm(b)
    assert err <= rel * ref, f"{what}: |diff| {err:.3e} |ref| {ref:.3e}"


@pytest.mark.parametrize("seed", SEEDS)
def test_compensation_partials(seed):
    rng = np.random.default_rng(seed)
    args = [rng.normal(0, 3, 3), rng.normal(0, 1e-3, 3), rng.normal(0, 1e-3, 3),
            rng.normal(0, 1e-2, 3)]
    for fun, dfun in ((fsw.compensate_accel, fsw.compensate_accel_partials),
                      (fsw.compensate_gyro, fsw.compensate_gyro_partials)):
        for i, d in enumerate(dfun(*args)):
            assert_rel(_fd(fun, args, i, 1e-5), d, what=f"arg{i}")


# ---------------------------------------------------------------- F_hat
def error_derivative(xd_p, x_p, xd_0, x_0):
    """Error-state (81) derivative of a perturbed state relative to a reference one.

    Additive states: difference of derivatives; attitude: rate of the Gibbs rotation
    vector 2 E_v/E_4 of E = q_p (x) q_0^-1.
    """
    q = NAV_FULL["q"]
    out = np.empty(NAV.size)
    before = slice(0, q.start)
    after_f = slice(q.stop, xd_p.size)
    out[before] = xd_p[before] - xd_0[before]
    out[NAV["theta"].stop:] = xd_p[after_f] - xd_0[after_f]
    e = quat_mul(x_p[q], quat_conj(x_0[q]))
    ed = quat_mul(xd_p[q], quat_conj(x_0[q])) + quat_mul(x_p[q], quat_conj(xd_0[q]))
    out[NAV["theta"]] = 2.0 * (ed[:3] * e[3] - e[:3] * ed[3]) / e[3] ** 2
    return out


def perturb(x, j, h):
    th = NAV["theta"]
    xp = x.copy()
    if th.start <= j < th.stop:
        d = np.zeros(3)
        d[j - th.start] = h
        xp[NAV_FULL["q"]] = quat_mul(dq_small(d), x[NAV_FULL["q"]])
    else:
        xp[j if j < th.start else j + 1] += h
    return xp


def _step(j):
    name = NAV.names[j]
    if name.startswith(("r_o", "r_", "eps_map")):
        return 10.0
    if name.startswith("v_"):
        return 1e-2
    return 1e-6


def fd_F(x, a_meas, w_meas, inv_tau, inv_d, use_accel):
    args = (a_meas, w_meas, inv_tau, inv_d) + GRAV + (OMEGA_MOON, use_accel)
    xd0 = fsw.nav_derivative(x, *args)
    cols = []
    for j in range(NAV.size):
        h = _step(j)
        pm = []
        for s in (1.0, -1.0):
            xp = perturb(x, j, s * h)
            pm.append(error_derivative(fsw.nav_derivative(xp, *args), xp, xd0, x))
        cols.append((pm[0] - pm[1]) / (2 * h))
    return np.array(cols).T


@pytest.mark.parametrize("use_accel", [True, False])
@pytest.mark.parametrize("seed", SEEDS)
def test_F_hat_matches_finite_differences(seed, use_accel):
    _, x, a_meas, w_meas, inv_tau, inv_d = make_nav(seed)
    blocks = fsw.nav_jacobian(x, a_meas, w_meas, inv_tau, inv_d, *GRAV, OMEGA_MOON, use_accel)
    f = fsw.dense_F(*blocks)
    f_fd = fd_F(x, a_meas, w_meas, inv_tau, inv_d, use_accel)
    for rn, _ in NAV.blocks:
        for cn, _ in NAV.blocks:
            ref = f[NAV[rn], NAV[cn]]
            got = f_fd[NAV[rn], NAV[cn]]
            if np.all(ref == 0.0):
                assert np.max(np.abs(got)) < 1e-12, (rn, cn, np.max(np.abs(got)))
            else:
                assert_rel(got, ref, what=f"{rn}/{cn}")
    # structure: Markov and environment rows are diagonal (plus D_ev), accel coupling
    # exists only with accelerometer data
    np.testing.assert_array_equal(np.diag(f)[NAV["params"]], -inv_tau)
    assert np.any(f[NAV["v"], NAV["accel"]] != 0.0) == use_accel
    assert np.any(f[NAV["theta"], NAV["gyro"]] != 0.0)


def test_F_hat_appendix_b_form():
    """At zero parameters the blocks take the B4-B6 forms (with eq. 52-53 signs)."""
    _, x, a_meas, w_meas, inv_tau, inv_d = make_nav(8)
    x[NAV_FULL["params"]] = 0.0
    x[NAV_FULL["eps_map"]] = 0.0
    x[NAV_FULL["eps_grav"]] = 0.0
    d_d, d_p, d_e, diag_p, diag_e, d_ev = fsw.nav_jacobian(
        x, a_meas, w_meas, inv_tau, inv_d, *GRAV, OMEGA_MOON, True)
    t_l_i = quat_to_dcm(x[NAV_FULL["q"]]).T
    k = lambda n: NAV[n]  # noqa: E731  (kinematic rows/cols are the first 12 of NAV)
    np.testing.assert_allclose(d_d[k("r_o"), k("r_o")], _skew([0, 0, OMEGA_MOON]), atol=0)
    np.testing.assert_allclose(d_d[k("r"), k("v")], np.eye(3), atol=0)
    np.testing.assert_allclose(d_d[k("v"), k("theta")], -t_l_i @ _skew(a_meas), atol=1e-14)
    np.testing.assert_allclose(d_d[k("theta"), k("theta")], -_skew(w_meas), atol=0)
    p = lambda n: slice(param_offset(n), param_offset(n) + 3)  # noqa: E731
    np.testing.assert_allclose(d_p[k("v"), p("accel_f")], -t_l_i @ np.diag(a_meas), atol=1e-14)
    np.testing.assert_allclose(d_p[k("v"), p("accel_eps")], -t_l_i @ _skew(a_meas), atol=1e-14)
    np.testing.assert_allclose(d_p[k("v"), p("accel_b")], -t_l_i, atol=1e-15)
    np.testing.assert_allclose(d_p[k("theta"), p("gyro_b")], -np.eye(3), atol=0)
    np.testing.assert_allclose(d_e[k("v"), 3:6], np.eye(3), atol=0)
    np.testing.assert_allclose(diag_e, -np.linalg.norm(x[NAV_FULL["v"]]) * inv_d, rtol=1e-15)
    assert np.all(d_ev == 0.0)
    assert np.count_nonzero(d_p[:, 18:]) == 0  # only accel and gyro parameters couple


def test_noise_densities():
    _, x, a_meas, w_meas, inv_tau, inv_d = make_nav(5)
    x[NAV_FULL["params"]] = 0.0
    s_acc, s_gyr = np.full(3, 1.7e-4 ** 2), np.full(3, 8.727e-7 ** 2)
    s = fsw.imu_noise_density(x, a_meas, w_meas, s_acc, s_gyr, True)
    expect = np.zeros((12, 12))
    expect[NAV["v"], NAV["v"]] = np.diag(s_acc)  # isotropic: invariant under T_l^i
    expect[NAV["theta"], NAV["theta"]] = np.diag(s_gyr)
    np.testing.assert_allclose(s, expect, rtol=1e-12, atol=1e-14 * s_acc[0])  # round-off
    np.testing.assert_array_equal(s, s.T)
    s_off = fsw.imu_noise_density(x, a_meas, w_meas, s_acc, s_gyr, False)
    assert np.all(s_off[NAV["v"], :] == 0.0)
    g = fsw.nav_input_jacobian(x, a_meas, w_meas, True)
    np.testing.assert_allclose(g[NAV["v"], :3], quat_to_dcm(x[NAV_FULL["q"]]).T, atol=1e-15)
    # process noise keeps each Markov state at its steady-state variance:
    # 0 = 2 F_kk sigma^2 + S_kk
    sigma_p = np.random.default_rng(1).uniform(1e-6, 1e-2, 63)
    sigma_e = np.array([10.0, 10.0, 10.0, 2e-4, 2e-4, 2e-4])
    s_kin, s_p, s_e = fsw.process_noise_density(x, np.full(3, 1.6e-7), sigma_p, inv_tau,
                                                sigma_e, inv_d)
    _, _, _, diag_p, diag_e, _ = fsw.nav_jacobian(x, a_meas, w_meas, inv_tau, inv_d, *GRAV,
                                                  OMEGA_MOON, True)
    np.testing.assert_allclose(2 * diag_p * sigma_p ** 2 + s_p, 0.0, atol=1e-20)
    np.testing.assert_allclose(2 * diag_e * sigma_e ** 2 + s_e, 0.0, atol=1e-12)
    assert np.all(s_p[inv_tau == 0.0] == 0.0)
    np.testing.assert_array_equal(np.diag(s_kin)[NAV["v"]], 1.6e-7)
    assert np.count_nonzero(s_kin) == 3


def test_check_nav_state():
    with pytest.raises(ValueError, match="shape"):
        fsw.check_nav_state(np.zeros(81))


# ---------------------------------------------------------------- propagation
def rk4_reference(x, a_meas, w_meas, dt, inv_tau, inv_d, use_accel, n=200):
    """Fine RK4 of the continuous navigation equations with constant IMU outputs."""
    args = (a_meas, w_meas, inv_tau, inv_d) + GRAV + (OMEGA_MOON, use_accel)
    h = dt / n
    q = NAV_FULL["q"]
    for _ in range(n):
        k1 = fsw.nav_derivative(x, *args)
        k2 = fsw.nav_derivative(x + 0.5 * h * k1, *args)
        k3 = fsw.nav_derivative(x + 0.5 * h * k2, *args)
        k4 = fsw.nav_derivative(x + h * k3, *args)
        x = x + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        x[q] = quat_normalize(x[q])
    return x


@pytest.mark.parametrize("use_accel", [True, False])
@pytest.mark.parametrize("seed", SEEDS)
def test_propagate_nav_matches_fine_rk4(seed, use_accel):
    _, x, a_meas, w_meas, inv_tau, inv_d = make_nav(seed)
    dt = 0.1
    x1 = fsw.propagate_nav(x, a_meas * dt, w_meas * dt, dt, inv_tau, inv_d, *GRAV, OMEGA_MOON,
                           use_accel)
    ref = rk4_reference(x, a_meas, w_meas, dt, inv_tau, inv_d, use_accel)
    F = NAV_FULL
    w = np.linalg.norm(w_meas)
    a = np.linalg.norm(a_meas) if use_accel else 0.0
    # documented scheme error (x2 margin) plus the RK4 reference's own ~1e-9 m
    assert np.linalg.norm(x1[F["r"]] - ref[F["r"]]) < 2 * w * a * dt ** 3 / 12 + 1e-8
    assert np.linalg.norm(x1[F["v"]] - ref[F["v"]]) < 2 * w ** 2 * a * dt ** 3 / 24 + 1e-10
    # far below one interval of accelerometer (1.7e-4 m/s/rts) and gyro noise
    assert np.linalg.norm(x1[F["v"]] - ref[F["v"]]) < 1e-2 * 1.7e-4 * np.sqrt(dt)
    # attitude: exact for a constant compensated rate; what remains comes from the
    # Markov decay of the (deliberately large, 1e-3 rad/s, tau >= 50 s) gyro-parameter
    # estimates inside the interval; bound: 1e-3 of one interval of angle random walk
    assert np.linalg.norm(attitude_error(x1[F["q"]], ref[F["q"]])) < 1e-3 * 8.727e-7 * np.sqrt(dt)
    np.testing.assert_allclose(x1[F["r_o"]], ref[F["r_o"]], rtol=0, atol=1e-8)
    np.testing.assert_allclose(x1[F["params"]], ref[F["params"]], rtol=1e-12, atol=1e-18)
    np.testing.assert_allclose(x1[F["eps_map"]], ref[F["eps_map"]], rtol=1e-9)
    np.testing.assert_allclose(x1[F["eps_grav"]], ref[F["eps_grav"]], rtol=1e-9)
    # the step actually moved the state
    assert np.linalg.norm(x1[F["v"]] - x[F["v"]]) > 0.1


def test_propagate_nav_error_is_third_order():
    _, x, a_meas, w_meas, inv_tau, inv_d = make_nav(21)
    w_meas = np.array([0.0, 0.05, 0.02])
    errs = []
    for dt in (0.2, 0.4):
        x1 = fsw.propagate_nav(x, a_meas * dt, w_meas * dt, dt, inv_tau, inv_d, *GRAV,
                               OMEGA_MOON, True)
        ref = rk4_reference(x, a_meas, w_meas, dt, inv_tau, inv_d, True, n=400)
        errs.append(np.linalg.norm(x1[NAV_FULL["r"]] - ref[NAV_FULL["r"]]))
    assert 6.0 < errs[1] / errs[0] < 10.0


# ---------------------------------------------------------------- star camera
@pytest.mark.parametrize("seed", SEEDS)
def test_starcam_derived_measurement(seed):
    rng, x, *_ = make_nav(seed)
    q_hat = x[NAV_FULL["q"]]
    q_l_sc = _quat(dcm_from_rotvec(np.radians([90.0, 0.0, 0.0])))
    t_l_sc = quat_to_dcm(q_l_sc)
    arcsec = np.pi / 648000
    dth = rng.normal(0, 100 * arcsec, 3)
    eps = rng.normal(0, 50 * arcsec, 3)
    for eps_hat in (np.zeros(3), rng.normal(0, 50 * arcsec, 3)):
        q_true = quat_mul(dq_small(dth), q_hat)
        q_meas = ms.starcam_quat(q_true, q_l_sc, eps, np.zeros(3))
        z = starcam.starcam_derived(q_meas, q_hat, q_l_sc, eps_hat)
        lin = t_l_sc @ dth + eps - eps_hat
        mag = np.linalg.norm(dth) + np.linalg.norm(eps) + np.linalg.norm(eps_hat)
        assert np.linalg.norm(z - lin) < mag ** 2  # second-order residual
        assert np.linalg.norm(z - lin) < 1e-3 * np.linalg.norm(lin)
    # no error at all: z = 0 exactly (to round-off)
    z0 = starcam.starcam_derived(ms.starcam_quat(q_hat, q_l_sc, eps, np.zeros(3)), q_hat,
                                 q_l_sc, eps)
    np.testing.assert_allclose(z0, 0.0, atol=1e-14)


@pytest.mark.parametrize("seed", SEEDS)
def test_starcam_prediction_sensitivity(seed):
    rng, x, *_ = make_nav(seed, p_scale=1e-2)
    q_hat = x[NAV_FULL["q"]]
    eps_hat = x[_pslice("starcam_eps")].copy()
    q_l_sc = _quat(dcm_from_rotvec(np.radians([90.0, 0.0, 0.0])))
    z_hat, h = starcam.starcam_prediction(x, q_l_sc)
    np.testing.assert_array_equal(z_hat, 0.0)
    assert h.shape == (3, NAV.size)

    def z_of(dth, deps):
        q_meas = ms.starcam_quat(quat_mul(dq_small(dth), q_hat), q_l_sc, eps_hat + deps,
                                 np.zeros(3))
        return starcam.starcam_derived(q_meas, q_hat, q_l_sc, eps_hat)

    zero = np.zeros(3)
    h_th = _fd(lambda d: z_of(d, zero), [zero], 0, 1e-6)
    h_e = _fd(lambda d: z_of(zero, d), [zero], 0, 1e-6)
    assert_rel(h_th, h[:, NAV["theta"]], what="theta")
    assert_rel(h_e, h[:, NAV["starcam_eps"]], what="eps")
    mask = np.ones(NAV.size, bool)
    mask[NAV["theta"]] = False
    mask[NAV["starcam_eps"]] = False
    assert np.all(h[:, mask] == 0.0)
    # B15 at zero misalignment estimate
    x0 = x.copy()
    x0[_pslice("starcam_eps")] = 0.0
    _, h0 = starcam.starcam_prediction(x0, q_l_sc)
    np.testing.assert_allclose(h0[:, NAV["theta"]], quat_to_dcm(q_l_sc), atol=1e-15)
    np.testing.assert_allclose(h0[:, NAV["starcam_eps"]], np.eye(3), atol=1e-15)


# ---------------------------------------------------------------- control
def _att_perturb(q, d):
    return quat_mul(dq_small(d), q)


@pytest.mark.parametrize("seed", SEEDS)
def test_translational_control_partials(seed):
    rng, x, *_ = make_nav(seed)
    r_hat, v_hat, q_hat = x[NAV_FULL["r"]], x[NAV_FULL["v"]], x[NAV_FULL["q"]]
    r_nom = r_hat + rng.normal(0, 100, 3)
    v_nom = v_hat + rng.normal(0, 1, 3)
    a_nom = rng.normal(0, 3, 3)
    wn, zeta = 0.05, 0.7
    K_r = wn ** 2 * np.eye(3) + rng.normal(0, 1e-4, (3, 3))
    K_v = 2 * zeta * wn * np.eye(3)
    a_i, a_l = control.translational_command(r_nom, v_nom, a_nom, r_hat, v_hat, q_hat, K_r, K_v,
                                             True)
    np.testing.assert_allclose(a_i, a_nom + K_r @ (r_nom - r_hat) + K_v @ (v_nom - v_hat),
                               rtol=1e-13)
    np.testing.assert_allclose(a_l, quat_to_dcm(q_hat) @ a_i, rtol=1e-13, atol=1e-15)
    d_r, d_v, d_th = control.translational_command_partials(r_nom, v_nom, a_nom, r_hat, v_hat,
                                                            q_hat, K_r, K_v, True)

    def al(r, v, d):
        return control.translational_command(r_nom, v_nom, a_nom, r, v, _att_perturb(q_hat, d),
                                             K_r, K_v, True)[1]

    zero = np.zeros(3)
    assert_rel(_fd(lambda r: al(r, v_hat, zero), [r_hat], 0, 10.0), d_r, what="r")
    assert_rel(_fd(lambda v: al(r_hat, v, zero), [v_hat], 0, 1e-2), d_v, what="v")
    assert_rel(_fd(lambda d: al(r_hat, v_hat, d), [zero], 0, 1e-6), d_th, what="theta")
    # engine off: no command, no sensitivity
    a_i0, a_l0 = control.translational_command(r_nom, v_nom, a_nom, r_hat, v_hat, q_hat, K_r,
                                               K_v, False)
    assert np.all(a_i0 == 0.0) and np.all(a_l0 == 0.0)
    for d in control.translational_command_partials(r_nom, v_nom, a_nom, r_hat, v_hat, q_hat,
                                                    K_r, K_v, False):
        assert np.all(d == 0.0)


@pytest.mark.parametrize("seed", SEEDS)
def test_attitude_control_partials(seed):
    rng, x, *_ = make_nav(seed)
    q_hat = x[NAV_FULL["q"]]
    err = rng.normal(0, 0.2, 3)  # a sizeable error so the Gibbs terms matter
    q_nom = _att_perturb(q_hat, err)
    w_nom = rng.normal(0, 1e-3, 3)
    w_meas = rng.normal(0, 1e-2, 3)
    K_th = 2e4 * np.eye(3) + rng.normal(0, 1e3, (3, 3))
    K_w = 2.8e4 * np.eye(3)
    np.testing.assert_allclose(control.attitude_error_command(q_nom, q_hat), err, rtol=1e-12)
    t = control.attitude_command(q_nom, w_nom, q_hat, w_meas, K_th, K_w)
    np.testing.assert_allclose(t, K_th @ err + K_w @ (w_nom - w_meas), rtol=1e-12)
    d_th, d_w = control.attitude_command_partials(q_nom, w_nom, q_hat, w_meas, K_th, K_w)

    def tq(d, w):
        return control.attitude_command(q_nom, w_nom, _att_perturb(q_hat, d), w, K_th, K_w)

    zero = np.zeros(3)
    assert_rel(_fd(lambda d: tq(d, w_meas), [zero], 0, 1e-6), d_th, what="theta")
    assert_rel(_fd(lambda w: tq(zero, w), [w_meas], 0, 1e-5), d_w, what="omega")
    assert np.linalg.norm(d_th + K_th) > 1e-2 * np.linalg.norm(K_th)  # not just -K_theta
    # at zero error the attitude partial is -K_theta
    d0, _ = control.attitude_command_partials(q_hat, w_nom, q_hat, w_meas, K_th, K_w)
    np.testing.assert_allclose(d0, -K_th, atol=1e-12)


# ---------------------------------------------------------------- jit == python
def test_jit_matches_py_func():
    rng, x, a_meas, w_meas, inv_tau, inv_d = make_nav(17)
    q_hat = x[NAV_FULL["q"]]
    q_l_sc = _quat(dcm_from_rotvec(np.radians([90.0, 0.0, 0.0])))
    e3 = lambda s: rng.normal(0, s, 3)  # noqa: E731
    comp = (e3(3.0), e3(1e-3), e3(1e-3), e3(1e-2))
    K = 0.01 * np.eye(3) + rng.normal(0, 1e-3, (3, 3))
    nom = (x[NAV_FULL["r"]] + e3(10), x[NAV_FULL["v"]] + e3(1), e3(3))
    q_nom = _att_perturb(q_hat, e3(0.1))
    nav_args = (x, a_meas, w_meas, inv_tau, inv_d) + GRAV + (OMEGA_MOON, True)
    calls = [
        (navigation.compensate_accel, comp), (navigation.compensate_accel_partials, comp),
        (navigation.compensate_gyro, comp), (navigation.compensate_gyro_partials, comp),
        (navigation.nav_derivative, nav_args), (navigation.nav_jacobian, nav_args),
        (navigation.nav_input_jacobian, (x, a_meas, w_meas, True)),
        (navigation.imu_noise_density, (x, a_meas, w_meas, np.full(3, 3e-8), np.full(3, 1e-12),
                                        True)),
        (navigation.process_noise_density, (x, np.full(3, 1.6e-7), np.full(63, 1e-3), inv_tau,
                                            np.full(6, 1.0), inv_d)),
        (navigation.propagate_nav, (x, a_meas * 0.1, w_meas * 0.1, 0.1, inv_tau, inv_d) + GRAV
         + (OMEGA_MOON, True)),
        (starcam.starcam_derived, (ms.starcam_quat(q_hat, q_l_sc, e3(1e-4), e3(1e-4)), q_hat,
                                   q_l_sc, e3(1e-4))),
        (starcam.starcam_prediction, (x, q_l_sc)),
        (control.translational_command, nom + (x[NAV_FULL["r"]], x[NAV_FULL["v"]], q_hat, K, K,
                                               True)),
        (control.translational_command_partials, nom + (x[NAV_FULL["r"]], x[NAV_FULL["v"]],
                                                        q_hat, K, K, True)),
        (control.attitude_error_command, (q_nom, q_hat)),
        (control.attitude_command, (q_nom, e3(1e-3), q_hat, e3(1e-2), K, K)),
        (control.attitude_command_partials, (q_nom, e3(1e-3), q_hat, e3(1e-2), K, K)),
    ]
    for fun, args in calls:
        got = fun(*args)
        ref = fun.py_func(*args)
        got = got if isinstance(got, tuple) else (got,)
        ref = ref if isinstance(ref, tuple) else (ref,)
        assert len(got) == len(ref)
        for g, r in zip(got, ref):
            np.testing.assert_allclose(g, r, rtol=0.0, atol=1e-12, err_msg=fun.__name__)
