"""Strap-down IMU models (paper eqs. 24-29) with partials, and their integrated form.

Eq. 26: ``a~^l = [I + Diag f_a] dT(eps_a) T_i^l(q_i_l) a_ng^i + b_a + w_accel``
Eq. 27: ``omega~^l = [I + Diag f_g] dT(eps_g) omega^l + b_g + eta_gyro``

``a_ng^i = a_thrust^i + w_a^i`` is the non-gravitational acceleration. ``f``, ``eps``,
``b`` are the (3,) blocks ``accel_f, accel_eps, accel_b`` (``gyro_*``) of the
63-parameter vector (lunarnav.states). Attitude partials are with respect to the
body-frame error ``dtheta`` of ``q_i_l = dq(dtheta) (x) q_ref``, so
``T_i^l = (I - [dtheta x]) T_ref_i^l``; they are evaluated at ``dtheta = 0``.

Sampling model of the integrated outputs (:func:`imu_increments`), over one IMU
interval ``[t, t + dt]``:

* the true rate ``omega_l`` and the inertial non-gravitational acceleration ``a_ng_i``
  are constant over the interval, the attitude starts at ``q_i_l`` and turns with
  ``omega_l`` (exactly as lunarnav.rotations.quat_propagate), so the true increments
  are ``dtheta = omega_l dt`` and ``dv = int_0^dt T_i^l(s) a_ng_i ds`` in closed form
  (:func:`body_increments`);
* the error parameters are constant over the interval, so the scale factor and
  misalignment act on the true increments and the bias adds ``b dt``;
* the white noises ``w_accel`` and ``eta_gyro`` (eqs. 28-29) have spectral densities
  ``S_accel`` (m^2/s^3, accelerometer velocity random walk) and ``S_gyro`` (rad^2/s,
  gyro angle random walk) per axis; their integral over ``dt`` is Gaussian with
  variance ``S dt`` per axis, independent between intervals: ``sqrt(S dt) z``.

:func:`imu_output_into` is the single implementation of the sensor error model of
eqs. 26-27 (the allocation-free form the Monte Carlo tick loop calls);
:func:`accel_output` and :func:`gyro_output` call it.
"""

import math

import numpy as np
from numba import njit

from lunarnav.rotations import dT_apply_into, dT_small, dcm_apply_into, quat_to_dcm, skew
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
def body_increments(q_i_l, a_ng_i, omega_l, dt):
    """True IMU increments over ``[t, t + dt]`` for constant ``omega_l`` and ``a_ng_i``.

    ``T_i^l(s) = dcm_from_rotvec(omega_l s) T_i^l(t)`` (the exact motion of
    lunarnav.rotations.quat_propagate), hence with ``W = [omega_l x]``, ``w = |omega_l|``::

        dv_l = [dt I - (1 - cos(w dt))/w^2 W + (dt - sin(w dt)/w)/w^2 W^2] T_i^l(t) a_ng_i

    (series for small ``w dt``) and ``dtheta_l = omega_l dt``.

    Parameters
    ----------
    q_i_l : (4,) attitude at the start of the interval
    a_ng_i : (3,) non-gravitational acceleration, inertial (m/s^2)
    omega_l : (3,) angular velocity, body axes (rad/s)
    dt : interval (s)

    Returns
    -------
    dv_l : (3,) velocity increment in body axes (m/s); dtheta_l : (3,) rad.
    """
    wn2 = omega_l[0] ** 2 + omega_l[1] ** 2 + omega_l[2] ** 2
    wn = math.sqrt(wn2)
    x = wn * dt
    if x < 1e-2:
        x2 = x * x
        # (1 - cos x)/x^2 and (x - sin x)/x^3, series to x^4 (error < 1e-16)
        c1 = dt * dt * (0.5 - x2 / 24.0 + x2 * x2 / 720.0)
        c2 = dt * dt * dt * (1.0 / 6.0 - x2 / 120.0 + x2 * x2 / 5040.0)
    else:
        c1 = (1.0 - math.cos(x)) / wn2
        c2 = (dt - math.sin(x) / wn) / wn2
    sk = skew(omega_l)
    g = dt * np.eye(3) - c1 * sk + c2 * (sk @ sk)
    dv_l = g @ (quat_to_dcm(q_i_l) @ a_ng_i)
    return dv_l, omega_l * dt


@njit(cache=True)
def imu_increments(q_i_l, a_ng_i, omega_l, dt, p_accel, p_gyro, z_accel, z_gyro,
                   s_accel, s_gyro):
    """Measured IMU increments (delta-v, delta-theta) over one interval (eqs. 26-29).

    See the module docstring for the sampling model::

        dv~ = (I + Diag f_a) dT(eps_a) dv_l + b_a dt + sqrt(S_accel dt) z_accel
        dth~ = (I + Diag f_g) dT(eps_g) dtheta_l + b_g dt + sqrt(S_gyro dt) z_gyro

    Parameters
    ----------
    q_i_l, a_ng_i, omega_l, dt : as in :func:`body_increments`
    p_accel, p_gyro : (9,) parameter blocks ``(f, eps, b)`` of the accelerometer and the
        gyro (lunarnav.states order), SI
    z_accel, z_gyro : (3,) independent standard normal draws
    s_accel : (3,) accelerometer white-noise density per axis (m^2/s^3)
    s_gyro : (3,) gyro white-noise density per axis (rad^2/s)

    Returns
    -------
    dv_meas_l : (3,) m/s, body axes; dtheta_meas_l : (3,) rad, body axes.
    """
    dv_l, dth_l = body_increments(q_i_l, a_ng_i, omega_l, dt)
    dv = ((1.0 + p_accel[0:3]) * (dT_small(p_accel[3:6]) @ dv_l) + p_accel[6:9] * dt
          + np.sqrt(s_accel * dt) * z_accel)
    dth = ((1.0 + p_gyro[0:3]) * (dT_small(p_gyro[3:6]) @ dth_l) + p_gyro[6:9] * dt
           + np.sqrt(s_gyro * dt) * z_gyro)
    return dv, dth
