"""Strap-down IMU models (paper eqs. 24-29) with partials, and their integrated form.

Eq. 26: ``a~^l = [I + Diag f_a] dT(eps_a) T_i^l(q_i_l) a_ng^i + b_a + w_accel``
Eq. 27: ``omega~^l = [I + Diag f_g] dT(eps_g) omega^l + b_g + eta_gyro``

``a_ng^i = a_thrust^i + w_a^i`` is the non-gravitational acceleration. ``f``, ``eps``,
``b`` are the (3,) blocks ``accel_f, accel_eps, accel_b`` (``gyro_*``) of the
63-parameter vector (lunarnav.states). Attitude partials are with respect to the
body-frame error ``dtheta`` of ``q_i_l = dq(dtheta) (x) q_ref``, so
``T_i^l = (I - [dtheta x]) T_ref_i^l``; they are evaluated at ``dtheta = 0``.

Sampling model of the integrated outputs (:func:`imu_increments_into`, what the Monte
Carlo samples each IMU interval ``[t, t + dt]``):

* the gyro measures the rotation vector ``phi = rotvec(q(t+dt) (x) q(t)^*)`` of the
  interval's attitude change, i.e. eq. 27 at the mean rate ``phi/dt``, times ``dt``;
* the accelerometer measures eq. 26 at the mid-interval attitude ``q(phi/2) (x) q(t)``
  with the interval's (constant) non-gravitational acceleration, times ``dt``: the
  midpoint rule for ``int T_i^l(s) a_ng^i ds``, whose error is below
  ``|omega|^2 dt^3 |a_ng| / 12``;
* the error parameters are constant over the interval, so the scale factor and
  misalignment act on the increments and the bias adds ``b dt``;
* the white noises ``w_accel`` and ``eta_gyro`` (eqs. 28-29) have spectral densities
  ``S_accel`` (m^2/s^3, accelerometer velocity random walk) and ``S_gyro`` (rad^2/s,
  gyro angle random walk) per axis; their integral over ``dt`` is Gaussian with
  variance ``S dt`` per axis, independent between intervals: the caller passes the
  rate-domain samples ``sqrt(S/dt) z``.

:func:`imu_output_into` is the single implementation of the sensor error model of
eqs. 26-27 (the allocation-free form the Monte Carlo tick loop calls);
:func:`accel_output` and :func:`gyro_output` call it.
"""

import numpy as np
from numba import njit

from lunarnav.rotations import (dT_apply_into, dT_small, dcm_apply_into, quat_conj,
                                quat_from_rotvec, quat_mul, quat_to_dcm, rotvec_from_quat, skew)
from truth_sim.actuators import param_block


# ------------------------------------------------------------------ eqs. 26-27
@njit(cache=True)
def imu_output_into(x_l, p, off, noise, scale, out):
    """Sensor output ``((I + Diag f) dT(eps) x_l + b + noise) scale`` into ``out`` (eqs. 26-27).

    Parameters
    ----------
    x_l : (3,) true quantity in body axes: ``T_i^l a_ng^i`` (m/s^2) or ``omega_l`` (rad/s)
    p : parameter array; ``f, eps, b = p[off:off+3], p[off+3:off+6], p[off+6:off+9]``
        (the ``accel_*`` or ``gyro_*`` blocks, lunarnav.states order), SI
    off : int, offset of the ``f`` block in ``p``
    noise : (3,) white-noise sample, units of ``x_l``
    scale : float, multiplies the output (1 for the rate output, ``dt`` for an increment)
    out : (3,) output, body axes (written; may be ``x_l``, must not alias ``p``)
    """
    dT_apply_into(p[off + 3:off + 6], x_l, out)
    for i in range(3):
        out[i] = ((1.0 + p[off + i]) * out[i] + p[off + 6 + i] + noise[i]) * scale


@njit(cache=True)
def accel_output(q_i_l, a_ng_i, f, eps, b, w):
    """Accelerometer output in body axes (eq. 26).

    Parameters
    ----------
    q_i_l : (4,) attitude (scalar last), ``T_i^l = dcm(q_i_l)``
    a_ng_i : (3,) non-gravitational acceleration, inertial (m/s^2)
    f : (3,) scale factors (-); eps : (3,) misalignment (rad); b : (3,) bias (m/s^2)
    w : (3,) accelerometer noise sample (m/s^2)

    Returns
    -------
    (3,) measured non-gravitational acceleration, body axes (m/s^2).
    """
    out = np.empty(3)
    dcm_apply_into(q_i_l, a_ng_i, False, out)
    imu_output_into(out, param_block(f, eps, b), 0, w, 1.0, out)
    return out


@njit(cache=True)
def accel_output_partials(q_i_l, a_ng_i, f, eps, b, w):
    """Partials of :func:`accel_output`; each 3x3 with body-axis rows.

    Returns
    -------
    (d/dtheta, d/da_ng, d/df, d/deps, d/db):

    * ``(I + Diag f) dT(eps) [a^l x]`` with ``a^l = T_i^l a_ng`` (m/s^2/rad)
    * ``(I + Diag f) dT(eps) T_i^l`` (-, columns inertial)
    * ``Diag(dT(eps) a^l)`` (m/s^2)
    * ``(I + Diag f) [a^l x]`` (m/s^2/rad)
    * identity (also the partial with respect to ``w``)
    """
    t_i_l = quat_to_dcm(q_i_l)
    a_l = t_i_l @ a_ng_i
    d = dT_small(eps)
    sf = (1.0 + f).reshape((3, 1))  # row scaling == diag(1 + f) @ ...
    sk = skew(a_l)
    d_theta = sf * (d @ sk)
    d_a = sf * (d @ t_i_l)
    d_f = np.diag(d @ a_l)
    d_eps = sf * sk
    return d_theta, d_a, d_f, d_eps, np.eye(3)


# ------------------------------------------------------------------ eq. 27
@njit(cache=True)
def gyro_output(omega_l, f, eps, b, eta):
    """Gyro output in body axes (eq. 27).

    Parameters
    ----------
    omega_l : (3,) inertial angular velocity, body axes (rad/s)
    f : (3,) scale factors (-); eps : (3,) misalignment (rad); b : (3,) bias (rad/s)
    eta : (3,) gyro noise sample (rad/s)

    Returns
    -------
    (3,) measured angular velocity, body axes (rad/s).
    """
    out = np.empty(3)
    imu_output_into(omega_l, param_block(f, eps, b), 0, eta, 1.0, out)
    return out


@njit(cache=True)
def gyro_output_partials(omega_l, f, eps, b, eta):
    """Partials of :func:`gyro_output`; each 3x3, body axes.

    Returns
    -------
    (d/domega, d/df, d/deps, d/db): ``(I + Diag f) dT(eps)``, ``Diag(dT(eps) omega)``
    (rad/s), ``(I + Diag f) [omega x]`` (rad/s/rad), identity (also d/deta).
    """
    d = dT_small(eps)
    sf = (1.0 + f).reshape((3, 1))
    return sf * d, np.diag(d @ omega_l), sf * skew(omega_l), np.eye(3)


# ------------------------------------------------------------------ integrated outputs
@njit(cache=True)
def imu_increments_into(q0, q1, a_ng_i, p, off_accel, off_gyro, noise_accel, noise_gyro, dt,
                        use_accel, work, dv_out, dth_out):
    """Measured IMU increments over one interval (eqs. 26-29, sampling model above).

    Parameters
    ----------
    q0, q1 : (4,) attitude ``q_i_l`` at the start and the end of the interval
    a_ng_i : (3,) non-gravitational acceleration over the interval, inertial (m/s^2)
    p : parameter array holding the accelerometer and gyro ``(f, eps, b)`` blocks at
        ``off_accel`` and ``off_gyro`` (lunarnav.states order), SI
    noise_accel, noise_gyro : (3,) white-noise samples in rate units, ``sqrt(S/dt) z``
    dt : interval (s)
    use_accel : bool; False leaves the accelerometer unsampled (``dv_out`` = 0)
    work : (6,) scratch
    dv_out, dth_out : (3,) outputs, body axes (m/s, rad)
    """
    phi = rotvec_from_quat(quat_mul(q1, quat_conj(q0)))
    a_l = work[0:3]
    rate = work[3:6]
    if use_accel:
        q_mid = quat_mul(quat_from_rotvec(0.5 * phi), q0)
        dcm_apply_into(q_mid, a_ng_i, False, a_l)
        imu_output_into(a_l, p, off_accel, noise_accel, dt, dv_out)
    else:
        dv_out[:] = 0.0
    for i in range(3):
        rate[i] = phi[i] / dt
    imu_output_into(rate, p, off_gyro, noise_gyro, dt, dth_out)
