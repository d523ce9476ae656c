"""Point-mass + J2 lunar gravity (lunarnav.models.gravity) and the RK4 integrator."""

import math

import numpy as np
import pytest

from lunarnav.constants import GM_MOON, J2_MOON, R_J2_MOON, RHO_MOON
from lunarnav.models.gravity import gravity_accel, gravity_gradient, gravity_potential
from lunarnav.models.integrators import rk4_translational

SEEDS = (0, 1, 2, 3)
MU, J2, RREF = GM_MOON, J2_MOON, R_J2_MOON


def _rand_position(rng):
    """A point 10 m to 200 km above the mean radius, any direction."""
    u = rng.normal(size=3)
    return u / np.linalg.norm(u) * (RHO_MOON + rng.uniform(10.0, 200e3))


def _u_j2_reference(r):
    """J2 term of the potential written out (Vallado eq. 8-14 form), m^2/s^2."""
    rn = np.linalg.norm(r)
    return -MU / rn * J2 * (RREF / rn) ** 2 * 0.5 * (3.0 * r[2] ** 2 / rn**2 - 1.0)


def _grad(fun, r, h):
    """Central-difference gradient of a scalar function (step h in m)."""
    g = np.empty(3)
    for k in range(3):
        e = np.zeros(3)
        e[k] = h
        g[k] = (fun(r + e) - fun(r - e)) / (2 * h)
    return g


def _relerr(a, b):
    return np.abs(a - b).max() / np.abs(b).max()


@pytest.mark.parametrize("seed", SEEDS)
def test_potential_matches_reference(seed):
    r = _rand_position(np.random.default_rng(seed))
    u = MU / np.linalg.norm(r) + _u_j2_reference(r)
    assert gravity_potential(r, MU, J2, RREF) == pytest.approx(u, rel=1e-14)


@pytest.mark.parametrize("seed", SEEDS)
def test_j2_accel_is_gradient_of_j2_potential(seed):
    """J2 part of the acceleration (accel(J2) - accel(0)) = grad U_J2.

    Step 10 m: truncation ~ (h/r)^2 ~ 3e-11; round-off of U_J2 (~5e2 m^2/s^2) ~ 1e-13/20 m/s^2
    against a_J2 ~ 4e-4 m/s^2: ~1e-11. Tolerance 1e-6.
    """
    r = _rand_position(np.random.default_rng(seed))
    a_j2 = gravity_accel(r, MU, J2, RREF) - gravity_accel(r, MU, 0.0, RREF)
    num = _grad(_u_j2_reference, r, 10.0)
    assert _relerr(a_j2, num) < 1e-6
    # the whole field too, from the module's own potential
    num_all = _grad(lambda x: gravity_potential(x, MU, J2, RREF), r, 10.0)
    assert _relerr(gravity_accel(r, MU, J2, RREF), num_all) < 1e-6


def test_j2_zonal_symmetry():
    """At the equator a_J2 is radial and inward-strengthening; at the pole it is along z."""
    r_eq = np.array([RHO_MOON + 1e5, 0.0, 0.0])
    a = gravity_accel(r_eq, MU, J2, RREF)
    pm = gravity_accel(r_eq, MU, 0.0, RREF)
    assert a[1] == 0.0 and a[2] == 0.0
    # equatorial J2 factor: 1 + 1.5 J2 (R/r)^2
    assert a[0] / pm[0] == pytest.approx(1.0 + 1.5 * J2 * (RREF / r_eq[0]) ** 2, rel=1e-13)
    r_po = np.array([0.0, 0.0, RHO_MOON + 1e5])
    a = gravity_accel(r_po, MU, J2, RREF)
    pm = gravity_accel(r_po, MU, 0.0, RREF)
    assert a[2] / pm[2] == pytest.approx(1.0 - 3.0 * J2 * (RREF / r_po[2]) ** 2, rel=1e-13)


@pytest.mark.parametrize("seed", SEEDS)
def test_gradient_matches_finite_differences(seed):
    """Step 10 m: truncation ~ (h/r)^2 ~ 3e-11, round-off ~ 1e-16 * 1.6 / 20 ~ 1e-17 1/s^2
    against a gradient ~ 1e-6 1/s^2. Tolerance 1e-6 (relative to the largest entry)."""
    r = _rand_position(np.random.default_rng(seed))
    g = gravity_gradient(r, MU, J2, RREF)
    h = 10.0
    num = np.empty((3, 3))
    for k in range(3):
        e = np.zeros(3)
        e[k] = h
        num[:, k] = (gravity_accel(r + e, MU, J2, RREF)
                     - gravity_accel(r - e, MU, J2, RREF)) / (2 * h)
    assert _relerr(g, num) < 1e-6
    np.testing.assert_allclose(g, g.T, rtol=0, atol=1e-14 * np.abs(g).max())
    # the J2 part alone (its own scale ~ 1e-9 1/s^2)
    def a_j2(x):
        return gravity_accel(x, MU, J2, RREF) - gravity_accel(x, MU, 0.0, RREF)

    gj = g - gravity_gradient(r, MU, 0.0, RREF)
    numj = np.column_stack([(a_j2(r + h * e) - a_j2(r - h * e)) / (2 * h) for e in np.eye(3)])
    # round-off of the difference (~1e-16 * 1.6 m/s^2 / 20 m) against |G_J2| ~ 1e-9 1/s^2
    assert _relerr(gj, numj) < 1e-6


def test_point_mass_circular_orbit_closes():
    """A 100 km circular orbit (point mass) integrated with RK4 for one period returns to
    its start within 1e-3 m. Step: dt = T/ceil(T/1 s) = T/7068 ~ 0.99992 s (an integer number
    of steps). The closure error is ~2e-7 m at this step (1e-4 m at 5 s, 2e-3 m at 10 s)."""
    r0 = RHO_MOON + 100e3
    v0 = math.sqrt(MU / r0)
    period = 2 * math.pi * math.sqrt(r0**3 / MU)
    n = int(math.ceil(period / 1.0))
    dt = period / n
    # an inclined orbit so that all three axes move
    inc = 0.6
    r = np.array([r0, 0.0, 0.0])
    v = np.array([0.0, v0 * math.cos(inc), v0 * math.sin(inc)])
    start = r.copy()
    zero = np.zeros(3)
    for _ in range(n):
        r, v = rk4_translational(r, v, zero, dt, MU, 0.0, RREF)
    assert np.linalg.norm(r - start) <= 1e-3
    assert np.linalg.norm(v - np.array([0.0, v0 * math.cos(inc), v0 * math.sin(inc)])) <= 1e-6


def test_rk4_constant_external_accel():
    """With no gravity (mu = 0) RK4 is exact for a constant acceleration."""
    r, v, a = np.array([1.0, 2.0, 3.0]), np.array([0.1, -0.2, 0.3]), np.array([0.5, 0.0, -1.0])
    r1, v1 = rk4_translational(r, v, a, 2.0, 0.0, 0.0, RREF)
    np.testing.assert_allclose(r1, r + 2.0 * v + 0.5 * a * 4.0, atol=1e-14)
    np.testing.assert_allclose(v1, v + 2.0 * a, atol=1e-14)


@pytest.mark.parametrize("seed", SEEDS)
def test_kernels_equal_py_func(seed):
    rng = np.random.default_rng(seed)
    r = _rand_position(rng)
    v = rng.normal(size=3) * 1600.0
    a = rng.normal(size=3)
    assert gravity_potential(r, MU, J2, RREF) == pytest.approx(
        gravity_potential.py_func(r, MU, J2, RREF), rel=1e-15)
    np.testing.assert_allclose(gravity_accel(r, MU, J2, RREF),
                               gravity_accel.py_func(r, MU, J2, RREF), rtol=0, atol=1e-12)
    np.testing.assert_allclose(gravity_gradient(r, MU, J2, RREF),
                               gravity_gradient.py_func(r, MU, J2, RREF), rtol=0, atol=1e-12)
    out = rk4_translational(r, v, a, 1.0, MU, J2, RREF)
    ref = rk4_translational.py_func(r, v, a, 1.0, MU, J2, RREF)
    np.testing.assert_allclose(out[0], ref[0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(out[1], ref[1], rtol=0, atol=1e-12)
