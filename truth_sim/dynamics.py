"""Truth dynamics of the landing site and the lander (paper eqs. 7-11) with partials.

Frames: ``i`` Moon-centred inertial (z along the spin axis), ``l`` lander body.
Attitude error convention (lunarnav.rotations): ``q_i_l = dq(dtheta) (x) q_ref``, so
``T_i^l = (I - [dtheta x]) T_ref_i^l`` and ``dtheta`` is in body axes.

Each model function has its partials beside it (``<model>_partials``), returned as a
tuple of arrays in the order documented there. The sensor and actuator parameters and
the environment states follow first-order Markov processes propagated with their exact
discretization (lunarnav.models.markov); :func:`truth_derivative` therefore only
fills the deterministic lander and landing-site rates.
"""

import math

import numpy as np
from numba import njit

from lunarnav.models.gravity import gravity_accel, gravity_gradient
from lunarnav.rotations import cross, quat_normalize, quat_rate, quat_rate_into, quat_to_dcm, skew
from lunarnav.states import N_TRUTH_FULL, TRUTH_FULL

# Full-state offsets (numba compiles them as constants)
_R_O, _R, _V, _Q, _OMEGA, _EPS_GRAV = (TRUTH_FULL[b].start for b in
                                       ("r_o", "r", "v", "q", "omega", "eps_grav"))
_N_FULL = N_TRUTH_FULL


# ------------------------------------------------------------------ small linear algebra
@njit(cache=True)
def _solve3(a, b):
    """Solve ``a x = b`` for a 3x3 ``a`` and a (3,) or (3, m) ``b``.

    Gaussian elimination with partial pivoting (no explicit inverse); exact for a
    diagonal ``a``. A singular ``a`` gives inf/NaN entries.
    """
    m = a.copy()
    x = b.copy().reshape((3, -1))
    for c in range(3):
        p = c
        for r in range(c + 1, 3):
            if abs(m[r, c]) > abs(m[p, c]):
                p = r
        if p != c:
            for k in range(3):
                tmp = m[c, k]
                m[c, k] = m[p, k]
                m[p, k] = tmp
            for k in range(x.shape[1]):
                tmp = x[c, k]
                x[c, k] = x[p, k]
                x[p, k] = tmp
        for r in range(c + 1, 3):
            if m[r, c] != 0.0:
                f = m[r, c] / m[c, c]
                for k in range(c, 3):
                    m[r, k] -= f * m[c, k]
                for k in range(x.shape[1]):
                    x[r, k] -= f * x[c, k]
    for c in range(2, -1, -1):
        for k in range(x.shape[1]):
            s = x[c, k]
            for j in range(c + 1, 3):
                s -= m[c, j] * x[j, k]
            x[c, k] = s / m[c, c]
    return x


@njit(cache=True)
def _moon_rate_vector(omega_moon):
    w = np.zeros(3)
    w[2] = omega_moon
    return w


# ------------------------------------------------------------------ eq. 7: landing site
@njit(cache=True)
def site_rate(r_o_i, omega_moon):
    """Inertial velocity of the landing site ``r_o' = omega_moon^i x r_o^i`` (eq. 7).

    Parameters
    ----------
    r_o_i : (3,) inertial position of the landing site (m)
    omega_moon : float, Moon spin rate about inertial z (rad/s)

    Returns
    -------
    (3,) inertial velocity (m/s).
    """
    return cross(_moon_rate_vector(omega_moon), r_o_i)


@njit(cache=True)
def site_rate_partials(r_o_i, omega_moon):
    """Partial of :func:`site_rate`.

    Returns
    -------
    (d r_o'/d r_o,) = (``[omega_moon^i x]``,), 3x3, inertial (1/s).
    """
    return (skew(_moon_rate_vector(omega_moon)),)


# ------------------------------------------------------------------ eq. 9: translation
@njit(cache=True)
def translational_accel(r_i, a_thrust_i, eps_grav_i, w_a_i, mu, j2, r_ref):
    """Inertial acceleration of the lander (eq. 9).

    ``v' = a_grav(r) + a_thrust + eps_grav + w_a``.

    Parameters
    ----------
    r_i : (3,) inertial position (m)
    a_thrust_i : (3,) thrust acceleration, inertial (m/s^2), eq. 20
    eps_grav_i : (3,) gravity-model error, inertial (m/s^2)
    w_a_i : (3,) random non-gravitational acceleration sample, inertial (m/s^2)
    mu, j2, r_ref : gravity parameters (m^3/s^2, -, m)

    Returns
    -------
    (3,) acceleration (m/s^2), inertial.
    """
    return gravity_accel(r_i, mu, j2, r_ref) + a_thrust_i + eps_grav_i + w_a_i


@njit(cache=True)
def translational_accel_partials(r_i, a_thrust_i, eps_grav_i, w_a_i, mu, j2, r_ref):
    """Partials of :func:`translational_accel` (all 3x3, inertial rows and columns).

    Returns
    -------
    (d/dr, d/da_thrust, d/deps_grav, d/dw_a): the gravity gradient (1/s^2) and three
    identities. The attitude and actuator dependence enters through ``a_thrust_i``
    (see truth_sim.actuators.thrust_accel_partials).
    """
    eye = np.eye(3)
    return gravity_gradient(r_i, mu, j2, r_ref), eye, eye.copy(), eye.copy()


# ------------------------------------------------------------------ eq. 11: rotation
@njit(cache=True)
def rotational_accel_into(omega_l, torque_l, inertia_l, inertia_inv_l, w_alpha_l, out):
    """Angular acceleration from Euler's equation (eq. 11), into ``out`` (3,).

    ``omega' = I^-1 [-omega x (I omega) + T] + w_alpha`` with ``I^-1`` given
    (``inertia_inv_l``, solved once per run: the closed-loop kernel evaluates this four
    times per attitude sub-step). Arguments as :func:`rotational_accel`; returns ``out``.
    """
    w = omega_l
    inertia = inertia_l
    h0 = inertia[0, 0] * w[0] + inertia[0, 1] * w[1] + inertia[0, 2] * w[2]
    h1 = inertia[1, 0] * w[0] + inertia[1, 1] * w[1] + inertia[1, 2] * w[2]
    h2 = inertia[2, 0] * w[0] + inertia[2, 1] * w[1] + inertia[2, 2] * w[2]
    c0 = torque_l[0] - (w[1] * h2 - w[2] * h1)
    c1 = torque_l[1] - (w[2] * h0 - w[0] * h2)
    c2 = torque_l[2] - (w[0] * h1 - w[1] * h0)
    for i in range(3):
        out[i] = (inertia_inv_l[i, 0] * c0 + inertia_inv_l[i, 1] * c1 + inertia_inv_l[i, 2] * c2
                  + w_alpha_l[i])
    return out


@njit(cache=True)
def rotational_accel(omega_l, torque_l, inertia_l, w_alpha_l):
    """Angular acceleration from Euler's equation (eq. 11).

    ``omega' = I^-1 [-omega x (I omega) + T] + w_alpha`` (:func:`rotational_accel_into`,
    ``I^-1`` solved, not inverted).

    Parameters
    ----------
    omega_l : (3,) inertial angular velocity in body axes (rad/s)
    torque_l : (3,) actuator torque in body axes (N m), eq. 21
    inertia_l : (3, 3) inertia in body axes (kg m^2)
    w_alpha_l : (3,) random angular acceleration sample (rad/s^2)

    Returns
    -------
    (3,) angular acceleration (rad/s^2), body axes.
    """
    return rotational_accel_into(omega_l, torque_l, inertia_l, _solve3(inertia_l, np.eye(3)),
                                 w_alpha_l, np.empty(3))


@njit(cache=True)
def _rotational_rates_into(q, w, tq, inertia, inertia_inv, w_alpha, dq, dw):
    """Rates of the attitude quaternion (eq. 10) and body rate (eq. 11), into dq, dw."""
    quat_rate_into(q, w, dq)
    rotational_accel_into(w, tq, inertia, inertia_inv, w_alpha, dw)


@njit(cache=True)
def rotational_rk4_step(q, w, tq, inertia, inertia_inv, w_alpha, dt, work):
    """One RK4 step of the truth attitude and rate (eqs. 10-11), in place.

    Parameters
    ----------
    q : (4,) ``q_i_l``; w : (3,) body rate (rad/s), both updated in place
    tq : (3,) torque held over the step (N m); inertia, inertia_inv : (3, 3) kg m^2 and
        its inverse; w_alpha : (3,) random angular acceleration sample (rad/s^2)
    dt : step (s); work : (10, 4) scratch array

    The same scheme as :func:`truth_rk4_step` restricted to the rotational states
    (quaternion renormalized at the end), without allocations: the closed-loop kernel's
    attitude integrator, at the sub-steps of a control tick.
    """
    q0 = work[0]
    w0 = work[1]
    qa = work[2]
    wa = work[3]
    for i in range(4):
        q0[i] = q[i]
    for i in range(3):
        w0[i] = w[i]
    # k1
    _rotational_rates_into(q0, w0, tq, inertia, inertia_inv, w_alpha, work[4], work[5])
    for i in range(4):
        qa[i] = q0[i] + 0.5 * dt * work[4, i]
    for i in range(3):
        wa[i] = w0[i] + 0.5 * dt * work[5, i]
    # k2
    _rotational_rates_into(qa, wa, tq, inertia, inertia_inv, w_alpha, work[6], work[7])
    for i in range(4):
        qa[i] = q0[i] + 0.5 * dt * work[6, i]
    for i in range(3):
        wa[i] = w0[i] + 0.5 * dt * work[7, i]
    # k3
    _rotational_rates_into(qa, wa, tq, inertia, inertia_inv, w_alpha, work[8], work[9])
    for i in range(4):
        work[4, i] += 2.0 * work[6, i] + 2.0 * work[8, i]
    for i in range(3):
        work[5, i] += 2.0 * work[7, i] + 2.0 * work[9, i]
    for i in range(4):
        qa[i] = q0[i] + dt * work[8, i]
    for i in range(3):
        wa[i] = w0[i] + dt * work[9, i]
    # k4
    _rotational_rates_into(qa, wa, tq, inertia, inertia_inv, w_alpha, work[6], work[7])
    s = 0.0
    for i in range(4):
        q[i] = q0[i] + dt / 6.0 * (work[4, i] + work[6, i])
        s += q[i] * q[i]
    s = 1.0 / math.sqrt(s)
    for i in range(4):
        q[i] *= s
    for i in range(3):
        w[i] = w0[i] + dt / 6.0 * (work[5, i] + work[7, i])


@njit(cache=True)
def rotational_accel_partials(omega_l, torque_l, inertia_l, w_alpha_l):
    """Partials of :func:`rotational_accel` (3x3, body axes).

    Returns
    -------
    (d/domega, d/dtorque, d/dw_alpha) =
    (``I^-1 ([(I omega) x] - [omega x] I)`` (1/s), ``I^-1`` (1/(kg m^2)), identity).
    """
    h = inertia_l @ omega_l
    m = skew(h) - skew(omega_l) @ inertia_l
    d_omega = _solve3(inertia_l, m)
    d_torque = _solve3(inertia_l, np.eye(3))
    return d_omega, d_torque, np.eye(3)


# ------------------------------------------------------------------ eq. 10: attitude
@njit(cache=True)
def attitude_error_rate_partials(omega_l):
    """Linearized kinematics of the body-frame attitude error (eq. 10).

    With ``q = dq(dtheta) (x) q_ref``, ``q_ref' = 1/2 (omega_l, 0) (x) q_ref`` and the true
    rate ``omega_l + domega``::

        dtheta' = -[omega_l x] dtheta + domega

    (from ``T' = -[omega x] T`` for ``T = T_i^l``, applied to ``(I - [dtheta x]) T_ref``).

    Parameters
    ----------
    omega_l : (3,) reference angular velocity, body axes (rad/s)

    Returns
    -------
    (d dtheta'/d dtheta, d dtheta'/d omega): (``-[omega_l x]`` (1/s), identity), 3x3 body.
    """
    return -skew(omega_l), np.eye(3)


# ------------------------------------------------------------------ full truth derivative
@njit(cache=True)
def truth_derivative(x_full, a_thrust_l, torque_l, w_a_i, w_alpha_l, inertia_l,
                     omega_moon, mu, j2, r_ref):
    """Time derivative of the deterministic part of the full truth state (eqs. 7-11).

    Parameters
    ----------
    x_full : (85,) full truth state (lunarnav.states.TRUTH_FULL): r_o (m), r (m),
        v (m/s), q_i_l (scalar last), omega_l (rad/s), params (63), eps_map (m),
        eps_grav (m/s^2, inertial)
    a_thrust_l : (3,) actual thrust acceleration in body axes (m/s^2), i.e.
        truth_sim.actuators.thrust_accel_l; it is rotated with the current attitude,
        so that a thrust fixed in the body turns with the lander inside a step
    torque_l : (3,) actual torque, body axes (N m), truth_sim.actuators.torque_l
    w_a_i : (3,) random non-gravitational acceleration, inertial (m/s^2)
    w_alpha_l : (3,) random angular acceleration, body axes (rad/s^2)
    inertia_l : (3, 3) inertia, body axes (kg m^2)
    omega_moon : Moon spin rate (rad/s); mu, j2, r_ref : gravity parameters

    Returns
    -------
    (85,) derivative: r_o, r, v, q, omega filled; the parameter and environment
    entries are zero (they are propagated by the exact Markov discretization).
    """
    xd = np.zeros(_N_FULL)
    r_o = x_full[_R_O:_R_O + 3]
    r = x_full[_R:_R + 3]
    v = x_full[_V:_V + 3]
    q = x_full[_Q:_Q + 4]
    omega = x_full[_OMEGA:_OMEGA + 3]
    eps_grav = x_full[_EPS_GRAV:_EPS_GRAV + 3]
    t_l_i = quat_to_dcm(quat_normalize(q)).T
    a_thrust_i = t_l_i @ a_thrust_l
    xd[_R_O:_R_O + 3] = site_rate(r_o, omega_moon)
    xd[_R:_R + 3] = v
    xd[_V:_V + 3] = translational_accel(r, a_thrust_i, eps_grav, w_a_i, mu, j2, r_ref)
    xd[_Q:_Q + 4] = quat_rate(q, omega)
    xd[_OMEGA:_OMEGA + 3] = rotational_accel(omega, torque_l, inertia_l, w_alpha_l)
    return xd


@njit(cache=True)
def truth_rk4_step(x_full, a_thrust_l, torque_l, w_a_i, w_alpha_l, inertia_l,
                   omega_moon, mu, j2, r_ref, dt):
    """One RK4 step of :func:`truth_derivative` with the inputs held over the step.

    Same arguments as :func:`truth_derivative` plus ``dt`` (s). The body-frame thrust,
    the torque and the noise samples are held constant (zero-order hold); for white
    noise of density ``S`` the caller draws samples of variance ``S / dt``. The
    quaternion is renormalized at the end. Parameters and environment states are
    returned unchanged.

    Returns
    -------
    (85,) full truth state at ``t + dt``.
    """
    k1 = truth_derivative(x_full, a_thrust_l, torque_l, w_a_i, w_alpha_l, inertia_l,
                          omega_moon, mu, j2, r_ref)
    k2 = truth_derivative(x_full + 0.5 * dt * k1, a_thrust_l, torque_l, w_a_i, w_alpha_l,
                          inertia_l, omega_moon, mu, j2, r_ref)
    k3 = truth_derivative(x_full + 0.5 * dt * k2, a_thrust_l, torque_l, w_a_i, w_alpha_l,
                          inertia_l, omega_moon, mu, j2, r_ref)
    k4 = truth_derivative(x_full + dt * k3, a_thrust_l, torque_l, w_a_i, w_alpha_l,
                          inertia_l, omega_moon, mu, j2, r_ref)
    out = x_full + dt / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    out[_Q:_Q + 4] = quat_normalize(out[_Q:_Q + 4])
    return out
