"""The nominal's attitude rule: thrust along the body x axis, local level in coast.

:func:`attitude_history` gives the quaternion and body-rate histories of a flight
(:func:`nominal_attitude`, with the slews and blends below, and :func:`body_rate_from_quat`);
:func:`site_track` the inertial track of the landing site. Both the designed nominal
(:mod:`trajectory.design`) and an imported one (:mod:`trajectory.importer`) use them.
"""

import math

import numpy as np
from numba import njit

from lunarnav.constants import OMEGA_MOON
from lunarnav.frames import lvlh_dcm, moon_rotation_dcm
from lunarnav.rotations import (cross, dcm_to_quat, quat_conj, quat_from_rotvec, quat_mul,
                                quat_normalize, quat_to_dcm, rotvec_from_quat)
from trajectory.nominal import DT


@njit(cache=True)
def _norm(x):
    return math.sqrt(x[0] * x[0] + x[1] * x[1] + x[2] * x[2])


#: Slew from the coast (local-level) attitude to the PDI thrust attitude, s before PDI.
PDI_SLEW_DURATION = 80.0
#: Slew from the deorbit-burn attitude back to local level, s after the burn.
DEORBIT_SLEW_DURATION = 20.0
#: Window (s, centred on the switch) over which the attitudes of two guidance phases
#: are blended (the low trajectory's pitch-up at its 200 m gate is the large one).
JUMP_SLEW_DURATION = 10.0

@njit(cache=True)
def _frame_quat(x, y_ref):
    """``q_i_l`` of the body axes x_l = x, y_l = y_ref made orthogonal to x, z_l = x cross y_l."""
    xn = x / _norm(x)
    y = y_ref - (y_ref[0] * xn[0] + y_ref[1] * xn[1] + y_ref[2] * xn[2]) * xn
    y = y / _norm(y)
    z = cross(xn, y)
    t = np.empty((3, 3))
    t[0] = xn
    t[1] = y
    t[2] = z
    return dcm_to_quat(t)


@njit(cache=True)
def _local_level_quat(r_i, v_i):
    """Coast attitude: x_l retrograde horizontal, y_l cross-track (orbit normal), z_l down."""
    m = lvlh_dcm(r_i, v_i)
    return _frame_quat(-m[0], m[1])


@njit(cache=True)
def _smoothstep(u):
    """Quintic 0 -> 1 on [0, 1] with zero first and second derivatives at both ends."""
    if u <= 0.0:
        return 0.0
    if u >= 1.0:
        return 1.0
    return u * u * u * (10.0 + u * (-15.0 + 6.0 * u))


@njit(cache=True)
def nominal_attitude(t, r_i, v_i, a_i, normal_i, k_burn_end, k_pdi, n_pre, n_post,
                     switches, n_jump):
    """Nominal attitude history ``q_i_l`` (n, 4) of the whole flight.

    Burns: x_l along the thrust acceleration ``a_i``, y_l along ``normal_i`` (orbit
    normal) made orthogonal to x_l, z_l = x_l cross y_l. Coast: local level
    (:func:`_local_level_quat`). Quintic slews (in body axes, left-multiplied) blend
    the deorbit attitude back to local level over ``n_post`` steps after
    ``k_burn_end``, local level to the PDI thrust attitude over the ``n_pre`` steps
    before ``k_pdi``, and the attitudes on either side of each guidance phase switch
    (sample indices ``switches``) over ``n_jump`` steps centred on it, so that the
    attitude and its rate stay continuous.

    Returns ``(q_i_l, switches, angles)``: the blended switches and the attitude jump
    (rad) at each, in excess of the rotation extrapolated from the step before.
    """
    n = t.shape[0]
    dt = t[1] - t[0]
    q = np.empty((n, 4))
    raw = np.empty((n, 4))
    for k in range(n):
        if k < k_burn_end or k >= k_pdi:
            raw[k] = _frame_quat(a_i[k], normal_i[k])
        else:
            raw[k] = _local_level_quat(r_i[k], v_i[k])
        if k > 0 and (raw[k, 0] * raw[k - 1, 0] + raw[k, 1] * raw[k - 1, 1]
                      + raw[k, 2] * raw[k - 1, 2] + raw[k, 3] * raw[k - 1, 3]) < 0.0:
            raw[k] = -raw[k]
        q[k] = raw[k]
    # deorbit burn end -> local level
    if k_burn_end > 0:
        phi = rotvec_from_quat(quat_mul(raw[k_burn_end - 1], quat_conj(raw[k_burn_end])))
        for k in range(k_burn_end, min(k_burn_end + n_post, k_pdi)):
            s = _smoothstep((t[k] - t[k_burn_end]) / (n_post * dt))
            q[k] = quat_normalize(quat_mul(quat_from_rotvec((1.0 - s) * phi), raw[k]))
    # local level -> PDI thrust attitude
    ll = _local_level_quat(r_i[k_pdi], v_i[k_pdi])
    phi = rotvec_from_quat(quat_mul(raw[k_pdi], quat_conj(ll)))
    t0 = t[k_pdi] - n_pre * dt
    for k in range(max(k_pdi - n_pre, k_burn_end), k_pdi):
        s = _smoothstep((t[k] - t0) / (n_pre * dt))
        q[k] = quat_normalize(quat_mul(quat_from_rotvec(s * phi), raw[k]))
    # guidance phase switches: blend phase A's attitude (continued past the switch with
    # its last rate, tapering to zero over half the window) into phase B's (continued
    # back the same way) with the quintic weight, so that q and omega stay continuous
    jumps = np.zeros(switches.shape[0], dtype=np.int64)
    angles = np.zeros(switches.shape[0])
    n_j = 0
    half = n_jump // 2
    width = 2 * half * dt
    for j in switches:
        if j < k_pdi + 2 or j + 1 >= n or half == 0:
            continue
        w_a = rotvec_from_quat(quat_mul(raw[j - 1], quat_conj(raw[j - 2]))) / dt
        w_b = rotvec_from_quat(quat_mul(raw[j + 1], quat_conj(raw[j]))) / dt
        ext_a = quat_mul(quat_from_rotvec(w_a * dt), raw[j - 1])
        phi = rotvec_from_quat(quat_mul(raw[j], quat_conj(ext_a)))
        jumps[n_j] = j
        angles[n_j] = _norm(phi)
        n_j += 1
        t_s = t[j] - half * dt
        for k in range(max(j - half, k_pdi + 1), min(j + half + 1, n)):
            s = _smoothstep((t[k] - t_s) / width)
            if k < j:
                qa = raw[k]
                x = t[j] - t[k]
                qb = quat_mul(quat_from_rotvec(-w_b * (x - x * x / width)), raw[j])
            else:
                x = t[k] - t[j - 1]
                qa = quat_mul(quat_from_rotvec(w_a * (x - x * x / width)), raw[j - 1])
                qb = raw[k]
            d = rotvec_from_quat(quat_mul(qb, quat_conj(qa)))
            q[k] = quat_normalize(quat_mul(quat_from_rotvec(s * d), qa))
    for k in range(1, n):
        if (q[k, 0] * q[k - 1, 0] + q[k, 1] * q[k - 1, 1] + q[k, 2] * q[k - 1, 2]
                + q[k, 3] * q[k - 1, 3]) < 0.0:
            q[k] = -q[k]
    return q, jumps[:n_j], angles[:n_j]


@njit(cache=True)
def body_rate_from_quat(t, q_i_l):
    """Body rate ``omega_l`` (n, 3) (rad/s) from a quaternion history on a uniform grid.

    Central difference ``omega_k = rotvec(q_{k+1} (x) q_{k-1}^*) / (2 dt)`` (the
    kinematics ``dq/dt = 1/2 (omega, 0) (x) q``), one-sided at both ends.
    """
    n = t.shape[0]
    w = np.empty((n, 3))
    for k in range(n):
        lo = max(k - 1, 0)
        hi = min(k + 1, n - 1)
        w[k] = rotvec_from_quat(quat_mul(q_i_l[hi], quat_conj(q_i_l[lo]))) / (t[hi] - t[lo])
    return w


def attitude_history(t, r_i, v_i, a_i, k_burn_end, k_pdi, switches, normal_f):
    """The project's attitude rule on a flight: ``(q_i_l, omega_l, jumps, jump_angles)``.

    The attitude reference normal is the orbit normal ``r x v`` in the deorbit burn and
    the coast and ``normal_f`` (a unit vector fixed to the Moon: the guidance-plane normal)
    in powered flight, from sample ``k_pdi`` on; ``k_burn_end`` is the first sample after
    the deorbit burn and ``switches`` the samples of the guidance phase switches
    (:func:`nominal_attitude`). The body rate is :func:`body_rate_from_quat`.
    """
    normal = np.cross(r_i, v_i)
    normal /= np.linalg.norm(normal, axis=1)[:, None]
    for k in range(k_pdi, t.shape[0]):
        normal[k] = moon_rotation_dcm(t[k], OMEGA_MOON).T @ normal_f
    q, jumps, jump_angles = nominal_attitude(
        t, r_i, v_i, a_i, normal, int(k_burn_end), int(k_pdi),
        int(round(PDI_SLEW_DURATION / DT)), int(round(DEORBIT_SLEW_DURATION / DT)),
        np.asarray(switches, dtype=np.int64), int(round(JUMP_SLEW_DURATION / DT)))
    return q, body_rate_from_quat(t, q), jumps, jump_angles


def site_track(t, site_f):
    """Inertial positions (n, 3) (m) at the times ``t`` (s) of a point fixed to the Moon at
    ``site_f`` (3,) (Moon-fixed axes, m): the landing site of a nominal."""
    return np.array([moon_rotation_dcm(tk, OMEGA_MOON).T @ site_f for tk in t])


def _quat_x_axis(q):
    return quat_to_dcm(q)[0]
