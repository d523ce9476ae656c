"""Translational and attitude control laws (paper eqs. 63-65, spec.md feed-forward).

Both laws track the nominal trajectory; their partials wrt the navigation error
states (``r_hat``, ``v_hat``, the small body-frame rotation ``dtheta_hat`` of
``q_hat = dq(dtheta_hat) (x) q_hat_ref``) and wrt the rate used by the attitude loop
are what LinCov needs to close the loop linearly. Gains are 3 x 3 matrices (scalar
gains times the identity in the usual case); units: ``K_r`` 1/s^2, ``K_v`` 1/s,
``K_theta`` N m/rad, ``K_omega`` N m s/rad.
"""

import numpy as np
from numba import njit

from lunarnav.linalg import mm as _mm, mv as _mv
from lunarnav.rotations import quat_conj, quat_mul, quat_to_dcm, skew


@njit(cache=True)
def translational_command(r_nom_i, v_nom_i, a_nom_i, r_hat_i, v_hat_i, q_hat_i_l, K_r, K_v,
                          thrusting):
    """Commanded thrust acceleration (eq. 63 with the nominal feed-forward), m/s^2.

    ``a_com_i = a_nom_i + K_r (r_nom - r_hat) + K_v (v_nom - v_hat)`` while thrusting,
    zero otherwise; ``a_com_l = T_hat_i^l a_com_i`` with the estimated attitude.

    Parameters
    ----------
    r_nom_i, v_nom_i, a_nom_i : (3,) nominal position (m), velocity (m/s), thrust
        acceleration (m/s^2), inertial
    r_hat_i, v_hat_i : (3,) navigation estimates, inertial
    q_hat_i_l : (4,) estimated attitude
    K_r, K_v : (3, 3) gains (1/s^2, 1/s)
    thrusting : bool, engine on

    Returns
    -------
    a_com_i, a_com_l : (3,) inertial and body-axis commands
    """
    a_i = np.zeros(3)
    if thrusting:
        a_i = a_nom_i + _mv(K_r, r_nom_i - r_hat_i) + _mv(K_v, v_nom_i - v_hat_i)
    return a_i, _mv(quat_to_dcm(q_hat_i_l), a_i)


@njit(cache=True)
def translational_command_partials(r_nom_i, v_nom_i, a_nom_i, r_hat_i, v_hat_i, q_hat_i_l, K_r,
                                   K_v, thrusting):
    """Partials of the body-axis command ``a_com_l`` of :func:`translational_command`.

    Returns ``(d_r, d_v, d_theta)``, each (3, 3): ``-T_hat K_r``, ``-T_hat K_v``,
    ``[a_com_l x]`` (wrt ``r_hat``, ``v_hat``, ``dtheta_hat``); zeros when not thrusting.
    The inertial command has ``-K_r``, ``-K_v`` and no attitude dependence.
    """
    if not thrusting:
        return np.zeros((3, 3)), np.zeros((3, 3)), np.zeros((3, 3))
    _, a_l = translational_command(r_nom_i, v_nom_i, a_nom_i, r_hat_i, v_hat_i, q_hat_i_l,
                                   K_r, K_v, thrusting)
    t = quat_to_dcm(q_hat_i_l)
    return -_mm(t, K_r), -_mm(t, K_v), skew(a_l)


@njit(cache=True)
def attitude_error_command(q_nom_i_l, q_hat_i_l):
    """Attitude control error ``dtheta_com`` of eq. 65, rad, (3,).

    ``(dtheta_com/2, 1) ~ q-bar_i^l (x) q_hat_l^i``, normalized by the scalar part
    (``2 q_v/q_4``, sign-invariant, the inverse of ``dq``): the rotation from the
    estimated to the nominal body frame, in body axes. NaN at 180 deg.
    """
    e = quat_mul(q_nom_i_l, quat_conj(q_hat_i_l))
    out = np.empty(3)
    if e[3] == 0.0:
        out[:] = np.nan
        return out
    for k in range(3):
        out[k] = 2.0 * e[k] / e[3]
    return out


@njit(cache=True)
def attitude_command(q_nom_i_l, omega_nom_l, q_hat_i_l, omega_meas_l, K_theta, K_omega):
    """Commanded torque ``T_com_l = K_theta dtheta_com + K_omega (omega_nom - omega)`` (eq. 64).

    Parameters
    ----------
    q_nom_i_l : (4,) nominal attitude; omega_nom_l : (3,) nominal rate (rad/s)
    q_hat_i_l : (4,) estimated attitude
    omega_meas_l : (3,) body rate used by the loop (rad/s): the compensated gyro output
    K_theta, K_omega : (3, 3) gains (N m/rad, N m s/rad)

    Returns
    -------
    (3,) torque command (N m), body axes.
    """
    dth = attitude_error_command(q_nom_i_l, q_hat_i_l)
    return _mv(K_theta, dth) + _mv(K_omega, omega_nom_l - omega_meas_l)


@njit(cache=True)
def attitude_command_partials(q_nom_i_l, omega_nom_l, q_hat_i_l, omega_meas_l, K_theta,
                              K_omega):
    """Partials of :func:`attitude_command` wrt ``dtheta_hat`` and ``omega_meas_l``.

    ``d dtheta_com / d dtheta_hat = -(I - [g x] + g g^T)`` with ``g = dtheta_com/2``
    (exact for the Gibbs form of eq. 65; ``-I`` at zero error).

    Returns
    -------
    d_theta : (3, 3) ``K_theta d dtheta_com/d dtheta_hat``
    d_omega : (3, 3) ``-K_omega``
    """
    g = 0.5 * attitude_error_command(q_nom_i_l, q_hat_i_l)
    j = -(np.eye(3) - skew(g) + np.outer(g, g))
    return _mm(K_theta, j), -K_omega.copy()
