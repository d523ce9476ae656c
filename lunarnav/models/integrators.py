"""Fixed-step integrators shared by the trajectory generator and the simulators."""

import numpy as np
from numba import njit

from lunarnav.models.gravity import gravity_accel_scalars


@njit(cache=True)
def rk4_translational(r_i, v_i, a_ext_i, dt, mu, j2, r_ref):
    """One RK4 step of ``r' = v, v' = a_grav(r) + a_ext`` with ``a_ext_i`` held constant.

    Parameters
    ----------
    r_i, v_i : (3,) inertial position (m) and velocity (m/s)
    a_ext_i : (3,) non-gravitational acceleration (m/s^2), constant over the step
    dt : step (s)

    Returns
    -------
    (r_i, v_i) after the step.
    """
    r_new = np.empty(3)
    v_new = np.empty(3)
    rk4_translational_into(r_i, v_i, a_ext_i, dt, mu, j2, r_ref, r_new, v_new)
    return r_new, v_new


@njit(cache=True)
def rk4_translational_into(r_i, v_i, a_ext_i, dt, mu, j2, r_ref, r_out, v_out):
    """:func:`rk4_translational` into ``r_out``, ``v_out`` (3,), allocation-free.

    The outputs may be the inputs (all inputs are read before anything is written).
    """
    rx, ry, rz = r_i[0], r_i[1], r_i[2]
    vx, vy, vz = v_i[0], v_i[1], v_i[2]
    ax, ay, az = a_ext_i[0], a_ext_i[1], a_ext_i[2]
    hh = 0.5 * dt
    g = gravity_accel_scalars(rx, ry, rz, mu, j2, r_ref)
    k1x, k1y, k1z = g[0] + ax, g[1] + ay, g[2] + az
    # stage 2: r + h/2 k1r (k1r = v), v + h/2 k1v
    r2x, r2y, r2z = rx + hh * vx, ry + hh * vy, rz + hh * vz
    v2x, v2y, v2z = vx + hh * k1x, vy + hh * k1y, vz + hh * k1z
    g = gravity_accel_scalars(r2x, r2y, r2z, mu, j2, r_ref)
    k2x, k2y, k2z = g[0] + ax, g[1] + ay, g[2] + az
    # stage 3 (k2r = v2)
    r3x, r3y, r3z = rx + hh * v2x, ry + hh * v2y, rz + hh * v2z
    v3x, v3y, v3z = vx + hh * k2x, vy + hh * k2y, vz + hh * k2z
    g = gravity_accel_scalars(r3x, r3y, r3z, mu, j2, r_ref)
    k3x, k3y, k3z = g[0] + ax, g[1] + ay, g[2] + az
    # stage 4 (k3r = v3)
    r4x, r4y, r4z = rx + dt * v3x, ry + dt * v3y, rz + dt * v3z
    v4x, v4y, v4z = vx + dt * k3x, vy + dt * k3y, vz + dt * k3z
    g = gravity_accel_scalars(r4x, r4y, r4z, mu, j2, r_ref)
    k4x, k4y, k4z = g[0] + ax, g[1] + ay, g[2] + az
    c = dt / 6.0
    r_out[0] = rx + c * (vx + 2.0 * v2x + 2.0 * v3x + v4x)
    r_out[1] = ry + c * (vy + 2.0 * v2y + 2.0 * v3y + v4y)
    r_out[2] = rz + c * (vz + 2.0 * v2z + 2.0 * v3z + v4z)
    v_out[0] = vx + c * (k1x + 2.0 * k2x + 2.0 * k3x + k4x)
    v_out[1] = vy + c * (k1y + 2.0 * k2y + 2.0 * k3y + k4y)
    v_out[2] = vz + c * (k1z + 2.0 * k2z + 2.0 * k3z + k4z)
