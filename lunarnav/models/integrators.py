"""Fixed-step integrators shared by the trajectory generator and the simulators."""

from numba import njit

from lunarnav.models.gravity import gravity_accel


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
    k1r = v_i
    k1v = gravity_accel(r_i, mu, j2, r_ref) + a_ext_i
    r2 = r_i + 0.5 * dt * k1r
    v2 = v_i + 0.5 * dt * k1v
    k2r = v2
    k2v = gravity_accel(r2, mu, j2, r_ref) + a_ext_i
    r3 = r_i + 0.5 * dt * k2r
    v3 = v_i + 0.5 * dt * k2v
    k3r = v3
    k3v = gravity_accel(r3, mu, j2, r_ref) + a_ext_i
    r4 = r_i + dt * k3r
    v4 = v_i + dt * k3v
    k4r = v4
    k4v = gravity_accel(r4, mu, j2, r_ref) + a_ext_i
    r_new = r_i + dt / 6.0 * (k1r + 2.0 * k2r + 2.0 * k3r + k4r)
    v_new = v_i + dt / 6.0 * (k1v + 2.0 * k2v + 2.0 * k3v + k4v)
    return r_new, v_new
