"""Truth models (truth_sim, paper eqs. 7-29): analytic partials against central finite
differences, kernels against their plain-Python ``py_func``, integrated forms against
independent references.

Relative error of a Jacobian: ``max|J - J_fd| / max|J_fd|`` (the whole matrix), <= 1e-6.
The models are at most quadratic in each argument except the gravity field and the
attitude, so the central differences are exact up to round-off for most of them.
"""

import math

import numpy as np
import pytest
from scipy import integrate
from scipy.linalg import expm

import truth_sim
from lunarnav import states
from lunarnav.constants import GM_MOON, J2_MOON, OMEGA_MOON, R_J2_MOON, RHO_MOON
from lunarnav.rotations import (
    attitude_error,
    quat_from_rotvec,
    quat_mul,
    quat_propagate,
    quat_to_dcm,
)
from truth_sim import actuators, dynamics, imu

SEEDS = (0, 1, 2, 3, 4)
TOL = 1e-6
GRAV = (GM_MOON, J2_MOON, R_J2_MOON)


# ------------------------------------------------------------------ helpers
def _unit_quat(rng):
    q = rng.normal(size=4)
    return q / np.linalg.norm(q)


def _jac(fun, x0, h):
    """Central-difference Jacobian of a vector function, columns = components of x0."""
    x0 = np.asarray(x0, dtype=float)
    cols = []
    for k in range(x0.size):
        e = np.zeros_like(x0)
        e[k] = h
        cols.append((np.asarray(fun(x0 + e)) - np.asarray(fun(x0 - e))) / (2 * h))
    return np.column_stack(cols)


def _jac_attitude(fun, q_ref, h=1e-6):
    """Jacobian with respect to dtheta of q = dq(dtheta) (x) q_ref (body-frame error)."""
    return _jac(lambda th: fun(quat_mul(quat_from_rotvec(th), q_ref)), np.zeros(3), h)


def _relerr(analytic, numeric):
    return np.abs(analytic - numeric).max() / np.abs(numeric).max()


def _check(analytic, numeric, tol=TOL, name=""):
    assert analytic.shape == numeric.shape, name
    err = _relerr(analytic, numeric)
    assert err <= tol, f"{name}: relative error {err:.2e} > {tol:.0e}"


def _inertia(rng, diagonal=False):
    """Altair-class inertia (~1e5 kg m^2), symmetric positive definite, maybe non-diagonal."""
    d = np.diag(rng.uniform(0.8e5, 1.6e5, 3))
    if diagonal:
        return d
    a = rng.normal(size=(3, 3)) * 1e4
    return d + 0.5 * (a + a.T) * 0.3


def _params(rng, scale_f=0.05, scale_eps=0.05, scale_b=0.1):
    return (scale_f * rng.normal(size=3), scale_eps * rng.normal(size=3),
            scale_b * rng.normal(size=3))


# ------------------------------------------------------------------ layout
def test_full_state_offsets_match_layout():
    f = states.TRUTH_FULL
    assert dynamics._R_O == f["r_o"].start
    assert dynamics._R == f["r"].start
    assert dynamics._V == f["v"].start
    assert dynamics._Q == f["q"].start and f["q"].stop - f["q"].start == 4
    assert dynamics._OMEGA == f["omega"].start
    assert dynamics._EPS_GRAV == f["eps_grav"].start
    assert dynamics._N_FULL == states.N_TRUTH_FULL


def test_parameter_blocks_used_by_the_models():
    """The (f, eps, b) order assumed by the IMU and actuator models."""
    for g in ("accel", "gyro", "thrust", "torque"):
        off = [states.param_offset(f"{g}_{k}") for k in ("f", "eps", "b")]
        assert off[1] == off[0] + 3 and off[2] == off[0] + 6


# ------------------------------------------------------------------ eq. 7
@pytest.mark.parametrize("seed", SEEDS)
def test_site_rate_and_partials(seed):
    rng = np.random.default_rng(seed)
    r_o = rng.normal(size=3) * RHO_MOON
    v = dynamics.site_rate(r_o, OMEGA_MOON)
    np.testing.assert_allclose(v, np.cross([0.0, 0.0, OMEGA_MOON], r_o), rtol=0, atol=1e-12)
    (d_r,) = dynamics.site_rate_partials(r_o, OMEGA_MOON)
    _check(d_r, _jac(lambda x: dynamics.site_rate(x, OMEGA_MOON), r_o, 100.0), name="d/dr_o")


# ------------------------------------------------------------------ eq. 9
@pytest.mark.parametrize("seed", SEEDS)
def test_translational_accel_partials(seed):
    rng = np.random.default_rng(seed)
    u = rng.normal(size=3)
    r = u / np.linalg.norm(u) * (RHO_MOON + rng.uniform(100.0, 150e3))
    a_t, eg, wa = rng.normal(size=3) * 3.0, rng.normal(size=3) * 2e-4, rng.normal(size=3) * 1e-3
    args = (r, a_t, eg, wa)

    def f(k):
        return lambda x: dynamics.translational_accel(
            *[x if j == k else a for j, a in enumerate(args)], *GRAV)

    acc = dynamics.translational_accel(*args, *GRAV)
    np.testing.assert_allclose(
        acc, truth_sim.translational_accel.py_func(*args, *GRAV), rtol=0, atol=1e-12)
    parts = dynamics.translational_accel_partials(*args, *GRAV)
    steps = (10.0, 1e-3, 1e-5, 1e-4)
    for k, (p, h, name) in enumerate(zip(parts, steps, ("r", "a_thrust", "eps_grav", "w_a"))):
        _check(p, _jac(f(k), args[k], h), name=f"d/d{name}")


# ------------------------------------------------------------------ eq. 11
@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("diagonal", (True, False))
def test_rotational_accel_and_partials(seed, diagonal):
    rng = np.random.default_rng(seed)
    inertia = _inertia(rng, diagonal)
    omega = rng.normal(size=3) * 0.05
    torque = rng.normal(size=3) * 2e3
    wal = rng.normal(size=3) * 1e-4
    alpha = dynamics.rotational_accel(omega, torque, inertia, wal)
    # Euler's equation holds: I (alpha - w) + omega x I omega = T
    resid = inertia @ (alpha - wal) + np.cross(omega, inertia @ omega) - torque
    assert np.abs(resid).max() <= 1e-12 * np.abs(torque).max()
    np.testing.assert_allclose(
        alpha - wal, np.linalg.solve(inertia, torque - np.cross(omega, inertia @ omega)),
        rtol=1e-13, atol=1e-18)
    d_om, d_t, d_w = dynamics.rotational_accel_partials(omega, torque, inertia, wal)
    _check(d_om, _jac(lambda x: dynamics.rotational_accel(x, torque, inertia, wal), omega, 1e-5),
           name="d/domega")
    _check(d_t, _jac(lambda x: dynamics.rotational_accel(omega, x, inertia, wal), torque, 1.0),
           name="d/dtorque")
    _check(d_w, _jac(lambda x: dynamics.rotational_accel(omega, torque, inertia, x), wal, 1e-5),
           name="d/dw_alpha")


def test_solve3_pivoting():
    """The 3x3 solve needs pivoting for a zero leading entry and is exact for a diagonal."""
    a = np.array([[0.0, 2.0, 1.0], [1.0, 0.0, 0.0], [3.0, 1.0, 5.0]])
    b = np.array([1.0, 2.0, 3.0])
    np.testing.assert_allclose(dynamics._solve3(a, b)[:, 0], np.linalg.solve(a, b), atol=1e-14)
    m = np.arange(9.0).reshape(3, 3)
    np.testing.assert_allclose(dynamics._solve3(a, m), np.linalg.solve(a, m), atol=1e-13)
    d = np.diag([3.0, 7.0, 11.0])
    assert np.array_equal(dynamics._solve3(d, b)[:, 0], b / np.diag(d))


# ------------------------------------------------------------------ eq. 10
@pytest.mark.parametrize("seed", SEEDS)
def test_attitude_error_rate_partials_against_propagation(seed):
    """Propagate q_ref with omega and q = dq(dtheta0) (x) q_ref with omega + domega over
    dt (quat_propagate, exact for constant rates); the finite-difference Jacobian of the
    final error [dtheta0, domega] -> dtheta(dt) equals expm([[F_th, F_om], [0, 0]] dt)."""
    rng = np.random.default_rng(seed)
    q_ref = _unit_quat(rng)
    omega = rng.normal(size=3) * 0.2
    dt = 3.0
    q_ref_end = quat_propagate(q_ref, omega, dt)

    def final_error(x):
        q0 = quat_mul(quat_from_rotvec(x[:3]), q_ref)
        return attitude_error(quat_propagate(q0, omega + x[3:], dt), q_ref_end)

    num = _jac(final_error, np.zeros(6), 1e-6)
    f_th, f_om = dynamics.attitude_error_rate_partials(omega)
    a = np.zeros((6, 6))
    a[:3, :3] = f_th
    a[:3, 3:] = f_om
    phi = expm(a * dt)[:3, :]
    _check(phi, num, name="attitude error transition")
    # a one-second check at a larger rate, where the -[w x] coupling dominates the transition
    omega2 = omega * 5.0
    q_end2 = quat_propagate(q_ref, omega2, 1.0)
    num2 = _jac(lambda x: attitude_error(
        quat_propagate(quat_mul(quat_from_rotvec(x[:3]), q_ref), omega2 + x[3:], 1.0), q_end2),
        np.zeros(6), 1e-6)
    f_th2, f_om2 = dynamics.attitude_error_rate_partials(omega2)
    _check(expm(np.block([[f_th2, f_om2], [np.zeros((3, 6))]]))[:3, :], num2,
           name="attitude error transition (fast)")


# ------------------------------------------------------------------ eq. 20-21
@pytest.mark.parametrize("seed", SEEDS)
def test_thrust_accel_and_partials(seed):
    rng = np.random.default_rng(seed)
    q = _unit_quat(rng)
    a_com = rng.normal(size=3) * 3.0
    f, eps, b = _params(rng)
    w = rng.normal(size=3) * 1e-2
    a_i = actuators.thrust_accel_i(q, a_com, f, eps, b, w)
    ref = quat_to_dcm(q).T @ ((np.eye(3) - _skew(eps)) @ ((1 + f) * a_com + b + w))
    np.testing.assert_allclose(a_i, ref, rtol=0, atol=1e-14)
    parts = actuators.thrust_accel_partials(q, a_com, f, eps, b, w)
    nums = (
        _jac_attitude(lambda qq: actuators.thrust_accel_i(qq, a_com, f, eps, b, w), q),
        _jac(lambda x: actuators.thrust_accel_i(q, x, f, eps, b, w), a_com, 1e-4),
        _jac(lambda x: actuators.thrust_accel_i(q, a_com, x, eps, b, w), f, 1e-5),
        _jac(lambda x: actuators.thrust_accel_i(q, a_com, f, x, b, w), eps, 1e-5),
        _jac(lambda x: actuators.thrust_accel_i(q, a_com, f, eps, x, w), b, 1e-5),
    )
    for p, n, name in zip(parts, nums, ("dtheta", "a_com", "f", "eps", "b")):
        _check(p, n, name=f"d/d{name}")
    # the noise enters like the bias
    _check(parts[4], _jac(lambda x: actuators.thrust_accel_i(q, a_com, f, eps, b, x), w, 1e-5),
           name="d/dw")


@pytest.mark.parametrize("seed", SEEDS)
def test_torque_and_partials(seed):
    rng = np.random.default_rng(seed)
    t_com = rng.normal(size=3) * 1e3
    f, eps, b = _params(rng, scale_b=10.0)
    w = rng.normal(size=3)
    tq = actuators.torque_l(t_com, f, eps, b, w)
    np.testing.assert_allclose(tq, (np.eye(3) - _skew(eps)) @ ((1 + f) * t_com + b + w),
                               rtol=0, atol=1e-11)
    parts = actuators.torque_partials(t_com, f, eps, b, w)
    nums = (
        _jac(lambda x: actuators.torque_l(x, f, eps, b, w), t_com, 1e-2),
        _jac(lambda x: actuators.torque_l(t_com, x, eps, b, w), f, 1e-5),
        _jac(lambda x: actuators.torque_l(t_com, f, x, b, w), eps, 1e-5),
        _jac(lambda x: actuators.torque_l(t_com, f, eps, x, w), b, 1e-2),
    )
    for p, n, name in zip(parts, nums, ("T_com", "f", "eps", "b")):
        _check(p, n, name=f"d/d{name}")


# ------------------------------------------------------------------ eq. 26-27
@pytest.mark.parametrize("seed", SEEDS)
def test_accel_output_and_partials(seed):
    rng = np.random.default_rng(seed)
    q = _unit_quat(rng)
    a_ng = rng.normal(size=3) * 3.0
    f, eps, b = _params(rng, scale_b=1e-3)
    w = rng.normal(size=3) * 1e-4
    out = imu.accel_output(q, a_ng, f, eps, b, w)
    ref = (1 + f) * ((np.eye(3) - _skew(eps)) @ (quat_to_dcm(q) @ a_ng)) + b + w
    np.testing.assert_allclose(out, ref, rtol=0, atol=1e-14)
    parts = imu.accel_output_partials(q, a_ng, f, eps, b, w)
    nums = (
        _jac_attitude(lambda qq: imu.accel_output(qq, a_ng, f, eps, b, w), q),
        _jac(lambda x: imu.accel_output(q, x, f, eps, b, w), a_ng, 1e-4),
        _jac(lambda x: imu.accel_output(q, a_ng, x, eps, b, w), f, 1e-5),
        _jac(lambda x: imu.accel_output(q, a_ng, f, x, b, w), eps, 1e-5),
        _jac(lambda x: imu.accel_output(q, a_ng, f, eps, x, w), b, 1e-5),
    )
    for p, n, name in zip(parts, nums, ("dtheta", "a_ng", "f", "eps", "b")):
        _check(p, n, name=f"d/d{name}")


@pytest.mark.parametrize("seed", SEEDS)
def test_gyro_output_and_partials(seed):
    rng = np.random.default_rng(seed)
    omega = rng.normal(size=3) * 0.05
    f, eps, b = _params(rng, scale_b=1e-5)
    eta = rng.normal(size=3) * 1e-6
    out = imu.gyro_output(omega, f, eps, b, eta)
    np.testing.assert_allclose(out, (1 + f) * ((np.eye(3) - _skew(eps)) @ omega) + b + eta,
                               rtol=0, atol=1e-16)
    parts = imu.gyro_output_partials(omega, f, eps, b, eta)
    nums = (
        _jac(lambda x: imu.gyro_output(x, f, eps, b, eta), omega, 1e-6),
        _jac(lambda x: imu.gyro_output(omega, x, eps, b, eta), f, 1e-5),
        _jac(lambda x: imu.gyro_output(omega, f, x, b, eta), eps, 1e-5),
        _jac(lambda x: imu.gyro_output(omega, f, eps, x, eta), b, 1e-6),
    )
    for p, n, name in zip(parts, nums, ("omega", "f", "eps", "b")):
        _check(p, n, name=f"d/d{name}")


# ------------------------------------------------------------------ IMU increments
def _increments(q0, q1, a_ng, p, n_a, n_g, dt, use_accel=True):
    work, dv, dth = np.empty(6), np.full(3, np.nan), np.full(3, np.nan)
    imu.imu_increments_into(q0, q1, a_ng, p, 0, 9, n_a, n_g, dt, use_accel, work, dv, dth)
    return dv, dth


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("rate", (0.3, 1e-4, 0.0))
def test_imu_increments_error_free_against_quadrature(seed, rate):
    """Error-free increments: dth = the rotation vector of the attitude change and
    dv = int_0^dt T_i^l(s) a_ng ds (quadrature, attitude of quat_propagate) to within
    the midpoint rule's bound |w|^2 dt^3 |a| / 12; a fast rotation, a slow one, none."""
    rng = np.random.default_rng(seed)
    q0 = _unit_quat(rng)
    a_ng = rng.normal(size=3) * 3.0
    omega = rng.normal(size=3)
    omega *= rate / np.linalg.norm(omega)
    dt = 0.5
    q1 = quat_propagate(q0, omega, dt)
    z3 = np.zeros(3)
    dv, dth = _increments(q0, q1, a_ng, np.zeros(18), z3, z3, dt)
    ref = np.array([
        integrate.quad(lambda s, k=k: (quat_to_dcm(quat_propagate(q0, omega, s)) @ a_ng)[k],
                       0.0, dt, epsabs=1e-15, epsrel=1e-13)[0] for k in range(3)])
    bound = rate ** 2 * dt ** 3 * np.linalg.norm(a_ng) / 12.0
    err = np.linalg.norm(dv - ref)
    assert err <= bound + 1e-13, (err, bound)
    if rate == 0.3:
        assert err > 0.05 * bound  # the bound is the midpoint rule's, not a loose one
    np.testing.assert_allclose(dth, omega * dt, rtol=0, atol=1e-15)
    dv0, dth0 = _increments(q0, q1, a_ng, np.zeros(18), z3, z3, dt, use_accel=False)
    np.testing.assert_array_equal(dv0, 0.0)
    np.testing.assert_array_equal(dth0, dth)


@pytest.mark.parametrize("seed", SEEDS)
def test_imu_increments_error_and_noise_model(seed):
    """Eqs. 26-27 on the increments: scale factor and misalignment act on them, the bias
    integrates to b dt and the noise to sqrt(S dt) z; the slow-motion limit is eq. 27."""
    rng = np.random.default_rng(seed)
    q0 = _unit_quat(rng)
    omega = 0.01 * rng.normal(size=3)
    a_ng = rng.normal(size=3) * 2.0
    dt = 0.1
    q1 = quat_propagate(q0, omega, dt)
    p_a = np.concatenate(_params(rng, 1e-3, 1e-4, 1e-3))
    p_g = np.concatenate(_params(rng, 1e-4, 1e-4, 1e-6))
    p = np.concatenate([p_a, p_g])
    s_a = np.full(3, 1.7e-4**2)  # m^2/s^3 (spec: 0.00017 m/s/sqrt(s))
    s_g = np.full(3, (0.00005 * math.pi / 180) ** 2)  # rad^2/s (0.00005 deg/sqrt(s))
    z_a, z_g = rng.standard_normal(3), rng.standard_normal(3)
    z3 = np.zeros(3)
    dv_t, dth_t = _increments(q0, q1, a_ng, np.zeros(18), z3, z3, dt)
    dv1, dth1 = _increments(q0, q1, a_ng, p, z3, z3, dt)
    ref_v = (1 + p_a[:3]) * ((np.eye(3) - _skew(p_a[3:6])) @ dv_t) + p_a[6:] * dt
    ref_t = (1 + p_g[:3]) * ((np.eye(3) - _skew(p_g[3:6])) @ dth_t) + p_g[6:] * dt
    np.testing.assert_allclose(dv1, ref_v, rtol=0, atol=1e-15)
    np.testing.assert_allclose(dth1, ref_t, rtol=0, atol=1e-17)
    np.testing.assert_allclose(
        dth1, imu.gyro_output(omega, p_g[:3], p_g[3:6], p_g[6:], z3) * dt, rtol=0, atol=1e-15)
    dv2, dth2 = _increments(q0, q1, a_ng, p, np.sqrt(s_a / dt) * z_a, np.sqrt(s_g / dt) * z_g,
                            dt)
    np.testing.assert_allclose(dv2 - dv1, np.sqrt(s_a * dt) * z_a, rtol=1e-9, atol=0)
    np.testing.assert_allclose(dth2 - dth1, np.sqrt(s_g * dt) * z_g, rtol=1e-6, atol=0)


# ------------------------------------------------------------------ full truth derivative
def _full_state(rng, inertia_diag=True):
    x = np.zeros(states.N_TRUTH_FULL)
    f = states.TRUTH_FULL
    u = rng.normal(size=3)
    x[f["r_o"]] = u / np.linalg.norm(u) * RHO_MOON
    r = RHO_MOON + 15e3
    x[f["r"]] = np.array([r, 0.0, 0.0])
    x[f["v"]] = np.array([0.0, 1.6e3, 20.0])
    q = _unit_quat(rng)
    x[f["q"]] = q * np.sign(q[3])
    x[f["omega"]] = rng.normal(size=3) * 0.02
    x[f["params"]] = rng.normal(size=63) * 1e-3
    x[f["eps_grav"]] = rng.normal(size=3) * 2e-4
    return x


@pytest.mark.parametrize("seed", SEEDS[:3])
def test_truth_derivative_assembles_the_models(seed):
    rng = np.random.default_rng(seed)
    f = states.TRUTH_FULL
    x = _full_state(rng)
    inertia = _inertia(rng)
    a_l, tq = rng.normal(size=3) * 3.0, rng.normal(size=3) * 1e3
    wa, wal = rng.normal(size=3) * 1e-3, rng.normal(size=3) * 1e-4
    xd = dynamics.truth_derivative(x, a_l, tq, wa, wal, inertia, OMEGA_MOON, *GRAV)
    q = x[f["q"]]
    np.testing.assert_array_equal(xd[f["r_o"]], dynamics.site_rate(x[f["r_o"]], OMEGA_MOON))
    np.testing.assert_array_equal(xd[f["r"]], x[f["v"]])
    a_i = quat_to_dcm(q).T @ a_l
    np.testing.assert_allclose(
        xd[f["v"]],
        dynamics.translational_accel(x[f["r"]], a_i, x[f["eps_grav"]], wa, *GRAV),
        rtol=0, atol=1e-14)
    np.testing.assert_allclose(xd[f["q"]], 0.5 * quat_mul(np.r_[x[f["omega"]], 0.0], q),
                               rtol=0, atol=1e-16)
    np.testing.assert_array_equal(
        xd[f["omega"]], dynamics.rotational_accel(x[f["omega"]], tq, inertia, wal))
    assert not xd[f["params"]].any() and not xd[f["eps_map"]].any()
    assert not xd[f["eps_grav"]].any()
    np.testing.assert_allclose(
        xd, dynamics.truth_derivative.py_func(x, a_l, tq, wa, wal, inertia, OMEGA_MOON, *GRAV),
        rtol=0, atol=1e-12)


def test_truth_rk4_step_coast_and_spin():
    """No thrust, torque or noise, spin about a principal axis: r, v follow
    rk4_translational, q follows quat_propagate (omega constant), r_o turns with the Moon."""
    from lunarnav.models.integrators import rk4_translational

    rng = np.random.default_rng(11)
    f = states.TRUTH_FULL
    x = _full_state(rng)
    inertia = np.diag([1.2e5, 1.5e5, 1.3e5])
    x[f["omega"]] = np.array([0.0, 0.03, 0.0])
    zero = np.zeros(3)
    dt, n = 0.5, 40
    y = x.copy()
    r, v = x[f["r"]].copy(), x[f["v"]].copy()
    for _ in range(n):
        y = dynamics.truth_rk4_step(y, zero, zero, zero, zero, inertia, OMEGA_MOON, *GRAV, dt)
        r, v = rk4_translational(r, v, x[f["eps_grav"]], dt, *GRAV)
    np.testing.assert_allclose(y[f["r"]], r, rtol=0, atol=1e-6)
    np.testing.assert_allclose(y[f["v"]], v, rtol=0, atol=1e-9)
    q_ref = quat_propagate(x[f["q"]], x[f["omega"]], n * dt)
    assert np.abs(attitude_error(y[f["q"]], q_ref)).max() < 1e-10
    np.testing.assert_allclose(y[f["omega"]], x[f["omega"]], rtol=0, atol=1e-15)
    ang = OMEGA_MOON * n * dt
    rot = np.array([[math.cos(ang), -math.sin(ang), 0.0], [math.sin(ang), math.cos(ang), 0.0],
                    [0.0, 0.0, 1.0]])
    np.testing.assert_allclose(y[f["r_o"]], rot @ x[f["r_o"]], rtol=0, atol=1e-6)
    np.testing.assert_array_equal(y[f["params"]], x[f["params"]])
    assert abs(np.linalg.norm(y[f["q"]]) - 1.0) < 1e-15


def test_truth_rk4_step_torque_free_invariants():
    """Torque-free tumbling (non-principal spin, non-diagonal inertia) keeps the inertial
    angular momentum T_l^i I omega and the rotational energy to RK4 accuracy."""
    rng = np.random.default_rng(21)
    f = states.TRUTH_FULL
    x = _full_state(rng)
    inertia = _inertia(rng)
    x[f["omega"]] = np.array([0.1, -0.05, 0.08])
    zero = np.zeros(3)

    def invariants(y):
        om = y[f["omega"]]
        h_i = quat_to_dcm(y[f["q"]]).T @ (inertia @ om)
        return h_i, 0.5 * om @ inertia @ om

    h0, e0 = invariants(x)
    y = x.copy()
    for _ in range(200):
        y = dynamics.truth_rk4_step(y, zero, zero, zero, zero, inertia, OMEGA_MOON, *GRAV, 0.1)
    h1, e1 = invariants(y)
    assert np.abs(h1 - h0).max() <= 1e-9 * np.linalg.norm(h0)
    assert abs(e1 - e0) <= 1e-9 * e0
    assert np.abs(y[f["omega"]] - x[f["omega"]]).max() > 1e-3  # it really tumbles


# ------------------------------------------------------------------ py_func equality
def _skew(v):
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def _assert_same(a, b, name):
    if isinstance(a, tuple):
        assert isinstance(b, tuple) and len(a) == len(b), name
        for x, y in zip(a, b):
            _assert_same(x, y, name)
    else:
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=0, atol=1e-12, err_msg=name)


@pytest.mark.parametrize("seed", SEEDS[:3])
def test_kernels_equal_py_func(seed):
    rng = np.random.default_rng(seed)
    q = _unit_quat(rng)
    v3 = [rng.normal(size=3) for _ in range(6)]
    f, eps, b = _params(rng)
    inertia = _inertia(rng)
    r = np.array([RHO_MOON + 1e4, 2e3, -5e3])
    om = v3[0] * 0.05
    x = _full_state(rng)
    cases = [
        (dynamics.site_rate, (v3[0] * RHO_MOON, OMEGA_MOON)),
        (dynamics.site_rate_partials, (v3[0] * RHO_MOON, OMEGA_MOON)),
        (dynamics.translational_accel, (r, v3[1], v3[2] * 1e-4, v3[3] * 1e-3, *GRAV)),
        (dynamics.translational_accel_partials, (r, v3[1], v3[2] * 1e-4, v3[3] * 1e-3, *GRAV)),
        (dynamics.rotational_accel, (om, v3[1] * 1e3, inertia, v3[2])),
        (dynamics.rotational_accel_partials, (om, v3[1] * 1e3, inertia, v3[2])),
        (dynamics.attitude_error_rate_partials, (om,)),
        (dynamics._solve3, (inertia, v3[1])),
        (dynamics.truth_rk4_step, (x, v3[1], v3[2] * 1e2, v3[3] * 1e-3, v3[4] * 1e-4, inertia,
                                   OMEGA_MOON, *GRAV, 0.1)),
        (actuators.thrust_accel_l, (v3[1], f, eps, b, v3[2])),
        (actuators.thrust_accel_i, (q, v3[1], f, eps, b, v3[2])),
        (actuators.thrust_accel_partials, (q, v3[1], f, eps, b, v3[2])),
        (actuators.torque_l, (v3[1] * 1e3, f, eps, b, v3[2])),
        (actuators.torque_partials, (v3[1] * 1e3, f, eps, b, v3[2])),
        (imu.accel_output, (q, v3[1], f, eps, b, v3[2])),
        (imu.accel_output_partials, (q, v3[1], f, eps, b, v3[2])),
        (imu.gyro_output, (om, f, eps, b, v3[2])),
        (imu.gyro_output_partials, (om, f, eps, b, v3[2])),
    ]
    for fn, args in cases:
        name = getattr(fn, "__name__", str(fn))
        _assert_same(fn(*args), fn.py_func(*args), name)
    q1 = quat_propagate(q, om, 0.1)
    p18 = rng.normal(size=18) * 1e-3
    for use_accel in (True, False):
        outs = []
        for fn in (imu.imu_increments_into, imu.imu_increments_into.py_func):
            work, dv, dth = np.empty(6), np.empty(3), np.empty(3)
            fn(q, q1, v3[1], p18, 0, 9, v3[4], v3[5], 0.1, use_accel, work, dv, dth)
            outs.append((dv, dth))
        _assert_same(outs[0], outs[1], "imu_increments_into")
    # truth_rk4_step positions are ~1.7e6 m: compare them relative to their size
    y = dynamics.truth_rk4_step(*cases[8][1])
    y_py = dynamics.truth_rk4_step.py_func(*cases[8][1])
    assert np.abs(y - y_py).max() <= 1e-15 * np.abs(y).max()


def test_package_exports():
    for name in truth_sim.__all__:
        assert callable(getattr(truth_sim, name)), name
