"""Thrust and torque actuator models (paper eqs. 18-23) with partials.

Eq. 20: ``a_thrust^i = T_l^i(q_i_l) dT(eps) {[I + Diag(f)] a_com^l + b + w}``
Eq. 21: ``T_torque^l = dT(eps) {[I + Diag(f)] T_com^l + b + w}``

with ``dT(eps) = I - [eps x]`` (first order, as the paper defines it). ``f``, ``eps``,
``b`` are the (3,) blocks ``thrust_f, thrust_eps, thrust_b`` (``torque_*``) of the
63-parameter vector (lunarnav.states). ``w`` is the actuation white-noise sample
(eqs. 22-23); the partial with respect to ``w`` equals the one with respect to ``b``.

Attitude partials are with respect to the body-frame error ``dtheta`` of
``q_i_l = dq(dtheta) (x) q_ref`` (``T_l^i = T_ref_l^i (I + [dtheta x])``), evaluated at
``dtheta = 0`` with ``q_ref`` the given ``q_i_l``.

:func:`actuator_into` is the single implementation of the braces of eqs. 20-21 (the
allocation-free form the Monte Carlo tick loop calls); :func:`thrust_accel_l`,
:func:`torque_l` and the partials call it.
"""

import numpy as np
from numba import njit

from lunarnav.rotations import dT_apply_into, dT_small, quat_to_dcm, skew


@njit(cache=True)
def _braces_into(cmd, p, off, w, out):
    """``m = (I + Diag f) cmd + b + w`` into ``out`` (3,), ``f, b = p[off:off+3], p[off+6:off+9]``."""
    for i in range(3):
        out[i] = (1.0 + p[off + i]) * cmd[i] + p[off + 6 + i] + w[i]


@njit(cache=True)
def actuator_into(cmd, p, off, w, out):
    """Actuator output ``dT(eps) {(I + Diag f) cmd + b + w}`` into ``out`` (eqs. 20-21).

    Parameters
    ----------
    cmd : (3,) command, body axes (m/s^2 for thrust, N m for torque)
    p : parameter array; ``f, eps, b = p[off:off+3], p[off+3:off+6], p[off+6:off+9]``
        (the ``thrust_*`` or ``torque_*`` blocks, lunarnav.states order), SI
    off : int, offset of the ``f`` block in ``p``
    w : (3,) actuation noise sample, units of ``cmd``
    out : (3,) output, body axes, units of ``cmd`` (written; must not alias ``p``)
    """
    _braces_into(cmd, p, off, w, out)
    dT_apply_into(p[off + 3:off + 6], out, out)


@njit(cache=True)
def param_block(f, eps, b):
    """(9,) parameter block ``(f, eps, b)``."""
    p = np.empty(9)
    p[0:3] = f
    p[3:6] = eps
    p[6:9] = b
    return p


@njit(cache=True)
def _errored(cmd, f, eps, b, w):
    """``dT(eps) m`` with ``m = (I + Diag f) cmd + b + w``; returns (result, m)."""
    p = param_block(f, eps, b)
    m = np.empty(3)
    _braces_into(cmd, p, 0, w, m)
    u = np.empty(3)
    dT_apply_into(eps, m, u)
    return u, m


@njit(cache=True)
def thrust_accel_l(a_com_l, f, eps, b, w):
    """Actual thrust acceleration in body axes, ``dT(eps){(I + Diag f) a_com + b + w}``.

    Parameters
    ----------
    a_com_l : (3,) commanded thrust acceleration, body axes (m/s^2)
    f : (3,) scale-factor errors (-); eps : (3,) misalignment (rad);
    b : (3,) bias (m/s^2); w : (3,) actuation noise sample (m/s^2)

    Returns
    -------
    (3,) thrust acceleration, body axes (m/s^2) (the braces of eq. 20 after ``dT``).
    """
    out = np.empty(3)
    actuator_into(a_com_l, param_block(f, eps, b), 0, w, out)
    return out


@njit(cache=True)
def thrust_accel_i(q_i_l, a_com_l, f, eps, b, w):
    """Actual thrust acceleration in inertial axes (eq. 20).

    Parameters
    ----------
    q_i_l : (4,) attitude quaternion (scalar last), ``T_i^l = dcm(q_i_l)``
    a_com_l, f, eps, b, w : as in :func:`thrust_accel_l`

    Returns
    -------
    (3,) thrust acceleration, inertial (m/s^2).
    """
    return quat_to_dcm(q_i_l).T @ thrust_accel_l(a_com_l, f, eps, b, w)


@njit(cache=True)
def thrust_accel_partials(q_i_l, a_com_l, f, eps, b, w):
    """Partials of :func:`thrust_accel_i`; each 3x3 with inertial rows.

    Returns
    -------
    (d/dtheta, d/da_com, d/df, d/deps, d/db):

    * ``-T_l^i [u x]`` with ``u = dT(eps) m`` (m/s^2/rad, columns body axes)
    * ``T_l^i dT(eps) (I + Diag f)`` (-)
    * ``T_l^i dT(eps) Diag(a_com)`` (m/s^2)
    * ``T_l^i [m x]`` with ``m = (I + Diag f) a_com + b + w`` (m/s^2/rad)
    * ``T_l^i dT(eps)`` (-), also the partial with respect to ``w``
    """
    t_l_i = quat_to_dcm(q_i_l).T
    u, m = _errored(a_com_l, f, eps, b, w)
    t_d = t_l_i @ dT_small(eps)
    d_theta = -(t_l_i @ skew(u))
    d_com = t_d * (1.0 + f)  # column scaling == t_d @ diag(1 + f)
    d_f = t_d * a_com_l
    d_eps = t_l_i @ skew(m)
    return d_theta, d_com, d_f, d_eps, t_d


@njit(cache=True)
def torque_l(T_com_l, f, eps, b, w):
    """Actual actuator torque in body axes (eq. 21).

    Parameters
    ----------
    T_com_l : (3,) commanded torque, body axes (N m)
    f : (3,) scale-factor errors (-); eps : (3,) misalignment (rad);
    b : (3,) bias (N m); w : (3,) actuation noise sample (N m)

    Returns
    -------
    (3,) torque, body axes (N m).
    """
    out = np.empty(3)
    actuator_into(T_com_l, param_block(f, eps, b), 0, w, out)
    return out


@njit(cache=True)
def torque_partials(T_com_l, f, eps, b, w):
    """Partials of :func:`torque_l`; each 3x3, body axes.

    Returns
    -------
    (d/dT_com, d/df, d/deps, d/db):
    ``dT(eps)(I + Diag f)``, ``dT(eps) Diag(T_com)`` (N m), ``[m x]`` with
    ``m = (I + Diag f) T_com + b + w`` (N m/rad), ``dT(eps)`` (also d/dw).
    """
    _, m = _errored(T_com_l, f, eps, b, w)
    d = dT_small(eps)
    return d * (1.0 + f), d * T_com_l, skew(m), d
