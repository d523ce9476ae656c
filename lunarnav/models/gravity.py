"""Point-mass + J2 lunar gravity and its gradient (paper eq. 9; Vallado's J2 model).

``r_i`` is the inertial position (m) with z along the Moon's spin axis; the J2
symmetry axis is taken as the spin axis.
"""

import numpy as np
from numba import njit


@njit(cache=True)
def gravity_potential(r_i, mu, j2, r_ref):
    """Gravitational potential U (m^2/s^2) with ``a = grad U``."""
    x, y, z = r_i[0], r_i[1], r_i[2]
    r2 = x * x + y * y + z * z
    r = np.sqrt(r2)
    return mu / r * (1.0 - j2 * (r_ref * r_ref / r2) * 0.5 * (3.0 * z * z / r2 - 1.0))


@njit(cache=True)
def gravity_accel_scalars(x, y, z, mu, j2, r_ref):
    """:func:`gravity_accel` on scalars, allocation-free: ``(ax, ay, az)`` (m/s^2)."""
    r2 = x * x + y * y + z * z
    r = np.sqrt(r2)
    r3 = r2 * r
    k = 1.5 * j2 * mu * r_ref * r_ref / (r2 * r3)
    zz = 5.0 * z * z / r2
    return (-mu * x / r3 - k * x * (1.0 - zz), -mu * y / r3 - k * y * (1.0 - zz),
            -mu * z / r3 - k * z * (3.0 - zz))


@njit(cache=True)
def gravity_accel(r_i, mu, j2, r_ref):
    """Acceleration ``a_grav^i(r^i)`` (m/s^2), shape (3,)."""
    a = np.empty(3)
    a[0], a[1], a[2] = gravity_accel_scalars(r_i[0], r_i[1], r_i[2], mu, j2, r_ref)
    return a


@njit(cache=True)
def gravity_gradient(r_i, mu, j2, r_ref):
    """Gravity gradient ``d a_grav / d r`` (1/s^2), shape (3, 3), symmetric."""
    x, y, z = r_i[0], r_i[1], r_i[2]
    r2 = x * x + y * y + z * z
    r = np.sqrt(r2)
    r3 = r2 * r
    r5 = r3 * r2
    g = np.empty((3, 3))
    p = np.empty(3)
    p[0] = x
    p[1] = y
    p[2] = z
    # point mass: -mu/r^3 (I - 3 r r^T / r^2)
    for a in range(3):
        for b in range(3):
            g[a, b] = 3.0 * mu * p[a] * p[b] / r5
        g[a, a] -= mu / r3
    # J2: a_J2 = -k(r) * [x(1 - 5 z^2/r^2), y(1 - 5 z^2/r^2), z(3 - 5 z^2/r^2)]
    # with k = c / r^5, c = 1.5 J2 mu R^2
    c = 1.5 * j2 * mu * r_ref * r_ref
    u = z * z / r2
    f = np.empty(3)
    f[0] = x * (1.0 - 5.0 * u)
    f[1] = y * (1.0 - 5.0 * u)
    f[2] = z * (3.0 - 5.0 * u)
    # d(1/r^5)/dp_b = -5 p_b / r^7 ; du/dp_b = (2 z delta_b2 r^2 - 2 z^2 p_b)/r^4
    du = np.empty(3)
    for b in range(3):
        du[b] = -2.0 * u * p[b] / r2
    du[2] += 2.0 * z / r2
    r7 = r5 * r2
    for a in range(3):
        base = 1.0 if a < 2 else 3.0
        for b in range(3):
            dfa = -5.0 * p[a] * du[b]
            if a == b:
                dfa += base - 5.0 * u
            g[a, b] += -c * (dfa / r5 - 5.0 * p[b] * f[a] / r7)
    return g
