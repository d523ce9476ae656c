"""Quaternion and DCM algebra of lunarnav.rotations."""

import numpy as np
import pytest
from scipy.linalg import expm

from lunarnav import rotations as rot

SEEDS = (0, 1, 2)


def _rand_quat(rng):
    q = rng.normal(size=4)
    return q / np.linalg.norm(q)


def _rand_rotvec(rng, max_angle=3.0):
    """Rotation vector with angle in (0, max_angle) rad, away from pi."""
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    return axis * rng.uniform(0.05, max_angle)


def _skew(v):
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


@pytest.mark.parametrize("seed", SEEDS)
def test_skew_and_cross(seed):
    rng = np.random.default_rng(seed)
    a, b = rng.normal(size=3), rng.normal(size=3)
    np.testing.assert_allclose(rot.skew(a) @ b, np.cross(a, b), rtol=0, atol=1e-14)
    np.testing.assert_allclose(rot.cross(a, b), np.cross(a, b), rtol=0, atol=1e-14)


@pytest.mark.parametrize("seed", SEEDS)
def test_composition_matches_dcm_product(seed):
    rng = np.random.default_rng(seed)
    q_a_b, q_b_c = _rand_quat(rng), _rand_quat(rng)
    q_a_c = rot.quat_mul(q_b_c, q_a_b)
    np.testing.assert_allclose(
        rot.quat_to_dcm(q_a_c), rot.quat_to_dcm(q_b_c) @ rot.quat_to_dcm(q_a_b), atol=1e-14
    )
    # the conjugate is the inverse rotation
    np.testing.assert_allclose(rot.quat_to_dcm(rot.quat_conj(q_a_b)), rot.quat_to_dcm(q_a_b).T,
                               atol=1e-14)


@pytest.mark.parametrize("seed", SEEDS)
def test_dcm_is_a_passive_rotation(seed):
    """dcm_from_rotvec(theta) = expm(-[theta x]) (frame rotation, maps a -> b components)."""
    rng = np.random.default_rng(seed)
    th = _rand_rotvec(rng)
    t = rot.dcm_from_rotvec(th)
    np.testing.assert_allclose(t, expm(-_skew(th)), atol=1e-13)
    np.testing.assert_allclose(t @ t.T, np.eye(3), atol=1e-14)
    assert np.linalg.det(t) == pytest.approx(1.0, abs=1e-14)


@pytest.mark.parametrize("seed", SEEDS)
def test_dcm_quat_round_trip(seed):
    rng = np.random.default_rng(seed)
    for _ in range(20):
        q = _rand_quat(rng)
        q2 = rot.dcm_to_quat(rot.quat_to_dcm(q))
        # same rotation up to the sign of the quaternion
        assert min(np.abs(q2 - q).max(), np.abs(q2 + q).max()) < 1e-14
    # each branch of Shepperd's method: rotations by ~pi about x, y, z and identity
    for th in (np.array([3.1, 0.1, 0.0]), np.array([0.0, 3.1, 0.1]), np.array([0.1, 0.0, 3.1]),
               np.zeros(3)):
        t = rot.dcm_from_rotvec(th)
        np.testing.assert_allclose(rot.quat_to_dcm(rot.dcm_to_quat(t)), t, atol=1e-14)


@pytest.mark.parametrize("seed", SEEDS)
def test_rotvec_round_trip(seed):
    rng = np.random.default_rng(seed)
    th = _rand_rotvec(rng)
    np.testing.assert_allclose(rot.rotvec_from_quat(rot.quat_from_rotvec(th)), th, atol=1e-14)
    tiny = th * 1e-10
    np.testing.assert_allclose(rot.rotvec_from_quat(rot.quat_from_rotvec(tiny)), tiny, rtol=1e-12,
                               atol=0)


@pytest.mark.parametrize("seed", SEEDS)
def test_small_angle_forms_second_order(seed):
    """dq_small agrees with the exact quaternion to 2nd order (error ~ |e|^3 / 24);
    dT_small = I - [e x] misses the exact DCM by 1/2 [e x]^2 + O(|e|^3)."""
    rng = np.random.default_rng(seed)
    u = rng.normal(size=3)
    u /= np.linalg.norm(u)
    for a in (1e-2, 1e-3):
        e = a * u
        dq_err = np.abs(rot.dq_small(e) - rot.quat_from_rotvec(e)).max()
        # exact vector part (e/2)(1 - a^2/24), dq_small's (e/2)(1 - a^2/8): difference e a^2/24
        assert dq_err <= 0.05 * a**3
        assert dq_err >= 0.01 * a**3 * np.abs(u).max()  # really third order, not zero
        exact = rot.dcm_from_rotvec(e)
        lin = rot.dT_small(e)
        sk = _skew(e)
        np.testing.assert_allclose(lin, np.eye(3) - sk, atol=1e-16)
        assert np.abs(exact - lin).max() <= a**2  # second-order difference
        assert np.abs(exact - (lin + 0.5 * sk @ sk)).max() <= a**3  # remainder third order


@pytest.mark.parametrize("seed", SEEDS)
def test_attitude_error_inverts_dq(seed):
    rng = np.random.default_rng(seed)
    q_ref = _rand_quat(rng)
    th = _rand_rotvec(rng, max_angle=2.5)
    q_true = rot.quat_mul(rot.quat_from_rotvec(th), q_ref)
    np.testing.assert_allclose(rot.attitude_error(q_true, q_ref), th, atol=1e-13)
    # sign-flipped quaternion: same rotation, same error
    np.testing.assert_allclose(rot.attitude_error(-q_true, q_ref), th, atol=1e-13)
    # dq_small: inverse to second order
    e = 1e-3 * rng.normal(size=3)
    err = rot.attitude_error(rot.quat_mul(rot.dq_small(e), q_ref), q_ref)
    assert np.abs(err - e).max() <= np.linalg.norm(e) ** 3
    # body-frame convention: T_true = (I - [dtheta x]) T_ref to first order
    t_true = rot.quat_to_dcm(rot.quat_mul(rot.dq_small(e), q_ref))
    np.testing.assert_allclose(t_true, (np.eye(3) - _skew(e)) @ rot.quat_to_dcm(q_ref),
                               atol=np.linalg.norm(e) ** 2)


@pytest.mark.parametrize("seed", SEEDS)
def test_kinematics_constant_rate(seed):
    """quat_propagate and an RK4 integration of quat_rate against T(t) = expm(-[w x] t) T0."""
    rng = np.random.default_rng(seed)
    q0 = _rand_quat(rng)
    omega = 0.3 * rng.normal(size=3)
    t_end = 5.0
    closed = expm(-_skew(omega) * t_end) @ rot.quat_to_dcm(q0)
    np.testing.assert_allclose(rot.quat_to_dcm(rot.quat_propagate(q0, omega, t_end)), closed,
                               atol=1e-13)
    # RK4 of dq/dt = quat_rate(q, omega); |omega| h ~ 0.005: global error ~ (|w| h)^4 ~ 1e-9
    n = 500
    h = t_end / n
    q = q0.copy()
    for _ in range(n):
        k1 = rot.quat_rate(q, omega)
        k2 = rot.quat_rate(q + 0.5 * h * k1, omega)
        k3 = rot.quat_rate(q + 0.5 * h * k2, omega)
        k4 = rot.quat_rate(q + h * k3, omega)
        q = q + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    assert abs(np.linalg.norm(q) - 1.0) < 1e-10  # the linear ODE preserves the norm
    np.testing.assert_allclose(rot.quat_to_dcm(q), closed, atol=1e-9)


@pytest.mark.parametrize("seed", SEEDS)
def test_quat_rate_gives_dcm_rate(seed):
    """d T_i^l / dt = -[omega x] T_i^l (central difference of quat_propagate)."""
    rng = np.random.default_rng(seed)
    q0 = _rand_quat(rng)
    q0 *= np.sign(q0[3])  # quat_propagate returns the non-negative-scalar representative
    omega = rng.normal(size=3)
    h = 1e-5
    num = (rot.quat_to_dcm(rot.quat_propagate(q0, omega, h))
           - rot.quat_to_dcm(rot.quat_propagate(q0, omega, -h))) / (2 * h)
    np.testing.assert_allclose(num, -_skew(omega) @ rot.quat_to_dcm(q0), atol=1e-9)
    # and quat_rate is the derivative of quat_propagate
    numq = (rot.quat_propagate(q0, omega, h) - rot.quat_propagate(q0, omega, -h)) / (2 * h)
    np.testing.assert_allclose(numq, rot.quat_rate(q0, omega), atol=1e-9)


def test_normalize_and_conj():
    q = np.array([1.0, 2.0, -2.0, 4.0])
    np.testing.assert_allclose(rot.quat_normalize(q), q / 5.0, atol=1e-16)
    np.testing.assert_array_equal(rot.quat_conj(q), [-1.0, -2.0, 2.0, 4.0])


@pytest.mark.parametrize("seed", SEEDS)
def test_kernels_equal_py_func(seed):
    rng = np.random.default_rng(seed)
    q, p = _rand_quat(rng), _rand_quat(rng)
    v, w = rng.normal(size=3), rng.normal(size=3)
    t = rot.quat_to_dcm(q)
    cases = [
        (rot.skew, (v,)), (rot.cross, (v, w)), (rot.quat_mul, (q, p)), (rot.quat_conj, (q,)),
        (rot.quat_normalize, (3.0 * q,)), (rot.quat_to_dcm, (q,)), (rot.dcm_to_quat, (t,)),
        (rot.quat_from_rotvec, (v,)), (rot.quat_from_rotvec, (1e-9 * v,)),
        (rot.rotvec_from_quat, (q,)), (rot.dq_small, (1e-3 * v,)), (rot.dT_small, (1e-3 * v,)),
        (rot.dcm_from_rotvec, (v,)), (rot.quat_propagate, (q, w, 0.7)), (rot.quat_rate, (q, w)),
        (rot.attitude_error, (q, p)),
        (rot.quat_mul_scalars, tuple(q) + tuple(p)), (rot.quat_from_rotvec_scalars, tuple(v)),
    ]
    for fn, args in cases:
        np.testing.assert_allclose(fn(*args), fn.py_func(*args), rtol=0, atol=1e-12,
                                   err_msg=fn.__name__)


def test_step_rotvecs_batch_equals_single_steps():
    rng = np.random.default_rng(3)
    q = np.array([_rand_quat(rng) for _ in range(6)])
    got = rot.step_rotvecs(q)
    want = [rot.rotvec_from_quat(rot.quat_mul(q[k], rot.quat_conj(q[k - 1]))) for k in range(1, 6)]
    assert got.shape == (5, 3)
    np.testing.assert_array_equal(got, np.array(want))
    np.testing.assert_allclose(rot.step_rotvecs.py_func(q), got, rtol=0, atol=1e-15)


def test_site_positions_batch_equals_single_times():
    from lunarnav.constants import OMEGA_MOON, RHO_MOON
    from lunarnav.frames import site_position, site_positions

    t = np.array([0.0, 12.5, 3600.0, 1.0e5])
    got = site_positions(t, 0.3, -1.1, RHO_MOON, OMEGA_MOON)
    want = np.array([site_position(x, 0.3, -1.1, RHO_MOON, OMEGA_MOON) for x in t])
    np.testing.assert_array_equal(got, want)
