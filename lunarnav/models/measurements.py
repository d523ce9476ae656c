"""Measurement models (paper eqs. 30-40) with their analytic partials.

One function per measurement equation, evaluated by the truth simulator with true
states (the caller adds the white noise of eqs. 33, 35, 38, 40; the star camera takes
its noise rotation ``nu`` explicitly, eq. 30) and by the flight software with its
estimates and zero noise. Because both sides call the same functions, the flight
measurement models equal the truth models by construction.

Partials
--------
Attitude partials are taken with respect to the small body-frame rotation ``dtheta``
of ``q_i_l = dq(dtheta) (x) q_ref``, i.e. ``T_i^l = (I - [dtheta x]) T_ref_i^l``, so a
body-frame vector ``u_l = T_i^l u_i`` has ``d u_l / d dtheta = [u_l x]``.
Misalignment partials are with respect to ``eps`` in ``dT(eps) = I - [eps x]`` (exact,
since ``dT`` is defined to first order). The star-camera output is a quaternion; its
partials describe the output's small rotation ``phi`` with ``q' = dq(phi) (x) q``.

Assembled rows
--------------
``<sensor>_truth_rows(x_full, ...)`` and ``<sensor>_nav_rows(x_full, ...)`` take the
full-state array of :mod:`lunarnav.states` (truth: 85 elements per ``TRUTH_FULL``,
navigation: 82 per ``NAV_FULL``) and return the predicted measurement and its
sensitivity matrix ``H`` (m x 84 in the ``TRUTH`` layout, m x 81 in the ``NAV``
layout). States a sensor does not see have zero columns.

TRN landmarks (docs/model_reference.md): one landmark per measurement, at the surface point below the
lander (position TRN) or where the TRN boresight meets the sphere of radius
``rho_moon`` (angles TRN); see :func:`trn_landmark`. Its offset from the site
``dr_l_i`` is then a fixed, known input (not differentiated).

Frames: ``i`` inertial, ``l`` body, ``s`` site (up, east, north); ``T_a_b`` is the DCM
from ``a`` to ``b`` (``T_a^b``), ``q_a_b`` the quaternion of ``b`` relative to ``a``.
SI units throughout (m, m/s, rad).
"""

import math

import numpy as np
from numba import njit

from lunarnav.constants import OMEGA_MOON, RHO_MOON
from lunarnav.linalg import mm as _mm, mv as _mv
from lunarnav.rotations import cross, dq_small, quat_mul, quat_to_dcm, skew
from lunarnav.sensors.base import LANDMARK_BELOW, LANDMARK_BORESIGHT  # trn_landmark's kinds
from lunarnav.states import NAV, NAV_FULL, PARAM_BLOCKS, TRUTH, TRUTH_FULL, param_offset


# ---------------------------------------------------------------- small helpers
@njit(cache=True)
def _scale_rows(f, a):
    """``(I + Diag(f)) a`` for a (3, n) matrix ``a``."""
    out = a.copy()
    for i in range(3):
        for j in range(a.shape[1]):
            out[i, j] = (1.0 + f[i]) * a[i, j]
    return out


@njit(cache=True)
def _dT(eps):
    """``dT(eps) = I - [eps x]``."""
    return np.eye(3) - skew(eps)


@njit(cache=True)
def _moon_rate(omega_moon):
    """Moon angular velocity vector (rad/s), inertial, about z."""
    w = np.zeros(3)
    w[2] = omega_moon
    return w


@njit(cache=True)
def small_rotation_jacobian(eps):
    """Jacobian of the relative rotation ``dq(eps + d) (x) dq(eps)^-1`` wrt ``d`` at 0.

    With ``dq(e) = normalize((e/2, 1))`` (Gibbs vector ``e/2``) the result is
    ``(I - [eps/2 x]) / (1 + |eps|^2/4)``, (3, 3); it is ``I`` to first order.
    """
    g = 0.5 * eps
    return (np.eye(3) - skew(g)) / (1.0 + g[0] * g[0] + g[1] * g[1] + g[2] * g[2])


# ---------------------------------------------------------------- star camera
@njit(cache=True)
def starcam_quat(q_i_l, q_l_sc, eps_sc, nu):
    """Star-camera output ``q~_i^sc = dq(nu) (x) dq(eps_sc) (x) q_l^sc (x) q_i^l`` (eq. 30).

    Parameters
    ----------
    q_i_l : (4,) lander attitude (scalar last)
    q_l_sc : (4,) nominal mounting ``q-bar_l^sc``
    eps_sc : (3,) mounting misalignment (rad), star-camera axes
    nu : (3,) measurement noise rotation (rad), star-camera axes (eq. 31)

    Returns
    -------
    (4,) unit quaternion ``q_i^sc``.
    """
    a = quat_mul(dq_small(nu), dq_small(eps_sc))
    a = quat_mul(a, q_l_sc)
    q = quat_mul(a, q_i_l)
    n = math.sqrt(q[0] ** 2 + q[1] ** 2 + q[2] ** 2 + q[3] ** 2)
    if q[3] < 0.0:
        n = -n
    return q / n


@njit(cache=True)
def starcam_quat_partials(q_i_l, q_l_sc, eps_sc, nu):
    """Partials of the star-camera output rotation ``phi`` (``q' = dq(phi) (x) q``).

    Returns
    -------
    d_theta : (3, 3) wrt the lander attitude error ``dtheta`` (= T_l^sc incl. eps, nu)
    d_eps : (3, 3) wrt ``eps_sc``
    d_nu : (3, 3) wrt ``nu``
    """
    dq_nu = dq_small(nu)
    a = quat_mul(quat_mul(dq_nu, dq_small(eps_sc)), q_l_sc)
    d_theta = quat_to_dcm(a)
    d_eps = _mm(quat_to_dcm(dq_nu), small_rotation_jacobian(eps_sc))
    d_nu = small_rotation_jacobian(nu)
    return d_theta, d_eps, d_nu


# ---------------------------------------------------------------- altimeter
@njit(cache=True)
def altimeter(r_i, f_alt, b_alt, b_terrain, h_terrain, rho_moon):
    """Altimeter output without noise (eq. 32), m.

    ``h~ = (1 + f_alt)(|r_i| - h_terrain - rho_moon) + b_alt + b_terrain``;
    the caller adds the white noise ``nu_alt`` (eq. 33).
    """
    rn = math.sqrt(r_i[0] ** 2 + r_i[1] ** 2 + r_i[2] ** 2)
    return (1.0 + f_alt) * (rn - h_terrain - rho_moon) + b_alt + b_terrain


@njit(cache=True)
def altimeter_partials(r_i, f_alt, b_alt, b_terrain, h_terrain, rho_moon):
    """Partials of :func:`altimeter` (compare B17).

    Returns
    -------
    d_r : (3,) ``(1 + f_alt) r^T/|r|``
    d_f, d_b, d_bterrain : float, ``|r| - h_terrain - rho_moon``, 1, 1
    """
    rn = math.sqrt(r_i[0] ** 2 + r_i[1] ** 2 + r_i[2] ** 2)
    d_r = (1.0 + f_alt) * r_i / rn
    return d_r, rn - h_terrain - rho_moon, 1.0, 1.0


# ---------------------------------------------------------------- velocimeter
@njit(cache=True)
def velocimeter(r_i, v_i, q_i_l, T_l_vel, f, eps, b, omega_moon):
    """Surface-relative velocity in velocimeter axes without noise (eq. 34), m/s, (3,).

    ``v~ = (I + Diag f) dT(eps) T_l^vel T_i^l (v_i - omega_moon x r_i) + b``;
    the caller adds the white noise ``nu_vel`` (eq. 35). ``omega_moon`` (rad/s) is the
    spin rate about inertial z.
    """
    u_i = v_i - cross(_moon_rate(omega_moon), r_i)
    s = _mv(T_l_vel, _mv(quat_to_dcm(q_i_l), u_i))
    m = s - cross(eps, s)
    return (1.0 + f) * m + b


@njit(cache=True)
def velocimeter_partials(r_i, v_i, q_i_l, T_l_vel, f, eps, b, omega_moon):
    """Partials of :func:`velocimeter` (compare B8), each (3, 3).

    Returns ``(d_r, d_v, d_theta, d_f, d_eps, d_b)``; at ``f = eps = 0`` these reduce
    to ``-T_i^vel [omega x]``, ``T_i^vel``, ``[v_rel x] T_l^vel``, ``Diag(v_rel)``,
    ``[v_rel x]``, ``I``.
    """
    wm = _moon_rate(omega_moon)
    u_i = v_i - cross(wm, r_i)
    T_i_l = quat_to_dcm(q_i_l)
    w_l = _mv(T_i_l, u_i)
    s = _mv(T_l_vel, w_l)
    m = s - cross(eps, s)
    a = _scale_rows(f, _mm(_dT(eps), T_l_vel))
    d_v = _mm(a, T_i_l)
    d_r = -_mm(d_v, skew(wm))
    d_theta = _mm(a, skew(w_l))
    d_f = np.diag(m)
    d_eps = _scale_rows(f, skew(s))
    d_b = np.eye(3)
    return d_r, d_v, d_theta, d_f, d_eps, d_b


# ---------------------------------------------------------------- TRN
@njit(cache=True)
def _landmark_rel_i(r_i, r_o_i, dr_l_i, T_s_i, eps_map_s):
    """Landmark relative to the lander, inertial: ``-r + r_o + dr_l + T_s^i eps_map``."""
    return -r_i + r_o_i + dr_l_i + _mv(T_s_i, eps_map_s)


@njit(cache=True)
def trn_los(r_i, r_o_i, dr_l_i, T_s_i, eps_map_s, q_i_l, T_l_trn, eps_trnang):
    """Landmark line of sight in TRN axes (eq. 37), m, (3,).

    ``l = dT(eps_trnang) T_l^trn T_i^l (-r_i + r_o_i + dr_l_i + T_s^i eps_map_s)``.

    Parameters
    ----------
    r_i : (3,) lander position (m), inertial
    r_o_i : (3,) landing-site position (m), inertial
    dr_l_i : (3,) landmark relative to the site (m), inertial (fixed input)
    T_s_i : (3, 3) DCM from site to inertial axes
    eps_map_s : (3,) terrain-map error (m), site axes
    q_i_l : (4,) lander attitude
    T_l_trn : (3, 3) nominal TRN mounting DCM ``T-bar_l^trn``
    eps_trnang : (3,) TRN misalignment (rad)
    """
    d = _landmark_rel_i(r_i, r_o_i, dr_l_i, T_s_i, eps_map_s)
    s = _mv(T_l_trn, _mv(quat_to_dcm(q_i_l), d))
    return s - cross(eps_trnang, s)


@njit(cache=True)
def trn_los_partials(r_i, r_o_i, dr_l_i, T_s_i, eps_map_s, q_i_l, T_l_trn, eps_trnang):
    """Partials of :func:`trn_los` (compare B13), each (3, 3).

    Returns ``(d_ro, d_r, d_theta, d_eps, d_map)``.
    """
    d = _landmark_rel_i(r_i, r_o_i, dr_l_i, T_s_i, eps_map_s)
    T_i_l = quat_to_dcm(q_i_l)
    w = _mv(T_i_l, d)
    s = _mv(T_l_trn, w)
    a = _mm(_dT(eps_trnang), T_l_trn)
    d_ro = _mm(a, T_i_l)
    d_r = -d_ro
    d_theta = _mm(a, skew(w))
    d_eps = skew(s)
    d_map = _mm(d_ro, T_s_i)
    return d_ro, d_r, d_theta, d_eps, d_map


@njit(cache=True)
def _focal_jacobian(l):
    j = np.zeros((2, 3))
    j[0, 0] = 1.0 / l[2]
    j[0, 2] = -l[0] / (l[2] * l[2])
    j[1, 1] = 1.0 / l[2]
    j[1, 2] = -l[1] / (l[2] * l[2])
    return j


@njit(cache=True)
def trn_angles(r_i, r_o_i, dr_l_i, T_s_i, eps_map_s, q_i_l, T_l_trn, eps_trnang):
    """Focal-plane coordinates ``(l_x/l_z, l_y/l_z)`` without noise (eq. 36), (2,).

    Arguments as :func:`trn_los`. NaN when the landmark is not in front of the sensor
    (``l_z <= 0``). The caller adds the noise ``nu_trnang`` (eq. 38).
    """
    l = trn_los(r_i, r_o_i, dr_l_i, T_s_i, eps_map_s, q_i_l, T_l_trn, eps_trnang)
    out = np.empty(2)
    if l[2] <= 0.0:
        out[:] = np.nan
        return out
    out[0] = l[0] / l[2]
    out[1] = l[1] / l[2]
    return out


@njit(cache=True)
def trn_angles_partials(r_i, r_o_i, dr_l_i, T_s_i, eps_map_s, q_i_l, T_l_trn, eps_trnang):
    """Partials of :func:`trn_angles` (B12 times B13), each (2, 3).

    Returns ``(d_ro, d_r, d_theta, d_eps, d_map)``.
    """
    l = trn_los(r_i, r_o_i, dr_l_i, T_s_i, eps_map_s, q_i_l, T_l_trn, eps_trnang)
    j = _focal_jacobian(l)
    d_ro, d_r, d_theta, d_eps, d_map = trn_los_partials(
        r_i, r_o_i, dr_l_i, T_s_i, eps_map_s, q_i_l, T_l_trn, eps_trnang)
    return _mm(j, d_ro), _mm(j, d_r), _mm(j, d_theta), _mm(j, d_eps), _mm(j, d_map)


@njit(cache=True)
def trn_position(r_i, r_o_i, dr_l_i, T_s_i, eps_map_s, q_i_l, T_l_trn, f, eps, b):
    """TRN position measurement in TRN axes without noise (eq. 39), m, (3,).

    ``(I + Diag f) dT(eps) T_l^trn T_i^l (-r_i + r_o_i + dr_l_i + T_s^i eps_map_s) + b``
    (the landmark relative to the lander, as eq. 39 is written). Arguments as
    :func:`trn_los`; ``f, eps, b`` the TRN-position scale factor, misalignment (rad) and
    bias (m). The caller adds the noise ``nu_trnpos`` (eq. 40).
    """
    d = _landmark_rel_i(r_i, r_o_i, dr_l_i, T_s_i, eps_map_s)
    s = _mv(T_l_trn, _mv(quat_to_dcm(q_i_l), d))
    m = s - cross(eps, s)
    return (1.0 + f) * m + b


@njit(cache=True)
def trn_position_partials(r_i, r_o_i, dr_l_i, T_s_i, eps_map_s, q_i_l, T_l_trn, f, eps, b):
    """Partials of :func:`trn_position` (compare B10), each (3, 3).

    Returns ``(d_ro, d_r, d_theta, d_f, d_eps, d_b, d_map)``.
    """
    d = _landmark_rel_i(r_i, r_o_i, dr_l_i, T_s_i, eps_map_s)
    T_i_l = quat_to_dcm(q_i_l)
    w = _mv(T_i_l, d)
    s = _mv(T_l_trn, w)
    m = s - cross(eps, s)
    a = _scale_rows(f, _mm(_dT(eps), T_l_trn))
    d_ro = _mm(a, T_i_l)
    d_r = -d_ro
    d_theta = _mm(a, skew(w))
    d_f = np.diag(m)
    d_eps = _scale_rows(f, skew(s))
    d_b = np.eye(3)
    d_map = _mm(d_ro, T_s_i)
    return d_ro, d_r, d_theta, d_f, d_eps, d_b, d_map


@njit(cache=True)
def trn_landmark(r_i, r_o_i, q_i_l, T_l_trn, kind, rho):
    """Landmark of one TRN measurement relative to the site, inertial (m), (3,).

    Parameters
    ----------
    r_i, r_o_i : (3,) lander and site positions (m), inertial
    q_i_l : (4,) lander attitude; T_l_trn : (3, 3) TRN mounting (boresight = TRN z axis)
    kind : int, :data:`LANDMARK_BELOW` (position TRN: ``rho r/|r|``) or
        :data:`LANDMARK_BORESIGHT` (angles TRN: first intersection of the boresight ray
        with the sphere of radius ``rho``)
    rho : sphere radius (m), normally ``rho_moon``

    Returns
    -------
    ``dr_l_i = p_landmark - r_o_i``; NaN if the boresight misses the sphere or
    ``kind`` is unknown.
    """
    out = np.empty(3)
    rn = math.sqrt(r_i[0] ** 2 + r_i[1] ** 2 + r_i[2] ** 2)
    if kind == LANDMARK_BELOW:
        for k in range(3):
            out[k] = rho * r_i[k] / rn - r_o_i[k]
        return out
    if kind != LANDMARK_BORESIGHT:
        out[:] = np.nan
        return out
    T_i_l = quat_to_dcm(q_i_l)
    # boresight in body axes = third row of T_l^trn; inertial = T_l^i b_l
    u = np.zeros(3)
    for k in range(3):
        for j in range(3):
            u[k] += T_i_l[j, k] * T_l_trn[2, j]
    ru = r_i[0] * u[0] + r_i[1] * u[1] + r_i[2] * u[2]
    disc = ru * ru - (rn * rn - rho * rho)
    if disc < 0.0:
        out[:] = np.nan
        return out
    t = -ru - math.sqrt(disc)
    if t < 0.0:
        out[:] = np.nan
        return out
    for k in range(3):
        out[k] = r_i[k] + t * u[k] - r_o_i[k]
    return out


class RowsContext:
    """What a sensor's rows need at one state, on one side: the context that
    :attr:`lunarnav.sensors.Sensor.rows_args` reads (LinCov's measurement rows and
    ``lunarnav verify`` build it).

    ``side`` and ``truth`` are the :class:`lunarnav.model_arrays.ModelArrays` whose mounts
    the rows use and the truth's: a TRN landmark is placed with the truth's mount, where
    the sensor really looks. ``t`` (s), the lander's ``r_i``, the site's ``r_o_i`` (m) and
    the attitude ``q_i_l``, and the site frame's ``T_s_i``. With ``strict`` a landmark the
    boresight misses raises; otherwise it is NaN.
    """

    rho = RHO_MOON
    omega = OMEGA_MOON

    def __init__(self, side, truth, t, r_i, r_o_i, q_i_l, T_s_i, strict=True):
        self._side, self._truth = side, truth
        self._t, self._r_i, self._r_o_i, self._q_i_l = t, r_i, r_o_i, q_i_l
        self.T_s_i = T_s_i
        self._strict = strict

    @property
    def q_l_sc(self):
        return self._side.q_l_sc

    def mount(self, name):
        return self._side.mounts[name]

    def landmark(self, name, kind):
        dr = trn_landmark(self._r_i, self._r_o_i, self._q_i_l, self._truth.mounts[name], kind,
                          RHO_MOON)
        if self._strict and not np.all(np.isfinite(dr)):
            raise ValueError(f"{name}: the TRN boresight misses the surface at t = {self._t:.1f} s")
        return dr


# ---------------------------------------------------------------- layout offsets
# Keys of the quantities a measurement reads; each layout gives, per key, the start
# of the quantity in the full-state array and in the error-state vector.
_KEYS = ("r_o", "r", "v", "att") + tuple(n for n, _ in PARAM_BLOCKS) + ("eps_map", "eps_grav")


def _offsets(full, err):
    fo, eo = [], []
    for k in _KEYS:
        if k == "att":
            fo.append(full["q"].start)
            eo.append(err["theta"].start)
        elif k in full:
            fo.append(full[k].start)
            eo.append(err[k].start)
        else:
            fo.append(full["params"].start + param_offset(k))
            eo.append(err[k].start)
    return np.array(fo, dtype=np.int64), np.array(eo, dtype=np.int64)


_TRUTH_FO, _TRUTH_EO = _offsets(TRUTH_FULL, TRUTH)
_NAV_FO, _NAV_EO = _offsets(NAV_FULL, NAV)
_N_TRUTH = TRUTH.size
_N_NAV = NAV.size

_K_RO = _KEYS.index("r_o")
_K_R = _KEYS.index("r")
_K_V = _KEYS.index("v")
_K_ATT = _KEYS.index("att")
_K_VEL_F = _KEYS.index("vel_f")
_K_VEL_E = _KEYS.index("vel_eps")
_K_VEL_B = _KEYS.index("vel_b")
_K_TRNPOS_F = _KEYS.index("trnpos_f")
_K_TRNPOS_E = _KEYS.index("trnpos_eps")
_K_TRNPOS_B = _KEYS.index("trnpos_b")
_K_TRNANG_E = _KEYS.index("trnang_eps")
_K_SC_E = _KEYS.index("starcam_eps")
_K_ALT_F = _KEYS.index("alt_f")
_K_ALT_B = _KEYS.index("alt_b")
_K_ALT_T = _KEYS.index("alt_terrain")
_K_MAP = _KEYS.index("eps_map")


@njit(cache=True)
def _get(x, fo, key, n):
    s = fo[key]
    return x[s:s + n].copy()


@njit(cache=True)
def _put(h, eo, key, block):
    s = eo[key]
    for i in range(block.shape[0]):
        for j in range(block.shape[1]):
            h[i, s + j] = block[i, j]


# ---------------------------------------------------------------- assembled rows
@njit(cache=True)
def _starcam_rows(x, fo, eo, n, q_l_sc):
    q = _get(x, fo, _K_ATT, 4)
    eps = _get(x, fo, _K_SC_E, 3)
    nu = np.zeros(3)
    z = starcam_quat(q, q_l_sc, eps, nu)
    d_th, d_e, _ = starcam_quat_partials(q, q_l_sc, eps, nu)
    h = np.zeros((3, n))
    _put(h, eo, _K_ATT, d_th)
    _put(h, eo, _K_SC_E, d_e)
    return z, h


@njit(cache=True)
def _altimeter_rows(x, fo, eo, n, h_terrain, rho_moon):
    r = _get(x, fo, _K_R, 3)
    f = x[fo[_K_ALT_F]]
    b = x[fo[_K_ALT_B]]
    bt = x[fo[_K_ALT_T]]
    z = np.empty(1)
    z[0] = altimeter(r, f, b, bt, h_terrain, rho_moon)
    d_r, d_f, d_b, d_bt = altimeter_partials(r, f, b, bt, h_terrain, rho_moon)
    h = np.zeros((1, n))
    for k in range(3):
        h[0, eo[_K_R] + k] = d_r[k]
    h[0, eo[_K_ALT_F]] = d_f
    h[0, eo[_K_ALT_B]] = d_b
    h[0, eo[_K_ALT_T]] = d_bt
    return z, h


@njit(cache=True)
def _velocimeter_rows(x, fo, eo, n, T_l_vel, omega_moon):
    r = _get(x, fo, _K_R, 3)
    v = _get(x, fo, _K_V, 3)
    q = _get(x, fo, _K_ATT, 4)
    f = _get(x, fo, _K_VEL_F, 3)
    e = _get(x, fo, _K_VEL_E, 3)
    b = _get(x, fo, _K_VEL_B, 3)
    z = velocimeter(r, v, q, T_l_vel, f, e, b, omega_moon)
    d_r, d_v, d_th, d_f, d_e, d_b = velocimeter_partials(r, v, q, T_l_vel, f, e, b, omega_moon)
    h = np.zeros((3, n))
    _put(h, eo, _K_R, d_r)
    _put(h, eo, _K_V, d_v)
    _put(h, eo, _K_ATT, d_th)
    _put(h, eo, _K_VEL_F, d_f)
    _put(h, eo, _K_VEL_E, d_e)
    _put(h, eo, _K_VEL_B, d_b)
    return z, h


@njit(cache=True)
def _trn_angles_rows(x, fo, eo, n, dr_l_i, T_s_i, T_l_trn):
    r = _get(x, fo, _K_R, 3)
    ro = _get(x, fo, _K_RO, 3)
    q = _get(x, fo, _K_ATT, 4)
    e = _get(x, fo, _K_TRNANG_E, 3)
    em = _get(x, fo, _K_MAP, 3)
    z = trn_angles(r, ro, dr_l_i, T_s_i, em, q, T_l_trn, e)
    d_ro, d_r, d_th, d_e, d_m = trn_angles_partials(r, ro, dr_l_i, T_s_i, em, q, T_l_trn, e)
    h = np.zeros((2, n))
    _put(h, eo, _K_RO, d_ro)
    _put(h, eo, _K_R, d_r)
    _put(h, eo, _K_ATT, d_th)
    _put(h, eo, _K_TRNANG_E, d_e)
    _put(h, eo, _K_MAP, d_m)
    return z, h


@njit(cache=True)
def _trn_position_rows(x, fo, eo, n, dr_l_i, T_s_i, T_l_trn):
    r = _get(x, fo, _K_R, 3)
    ro = _get(x, fo, _K_RO, 3)
    q = _get(x, fo, _K_ATT, 4)
    f = _get(x, fo, _K_TRNPOS_F, 3)
    e = _get(x, fo, _K_TRNPOS_E, 3)
    b = _get(x, fo, _K_TRNPOS_B, 3)
    em = _get(x, fo, _K_MAP, 3)
    z = trn_position(r, ro, dr_l_i, T_s_i, em, q, T_l_trn, f, e, b)
    d_ro, d_r, d_th, d_f, d_e, d_b, d_m = trn_position_partials(
        r, ro, dr_l_i, T_s_i, em, q, T_l_trn, f, e, b)
    h = np.zeros((3, n))
    _put(h, eo, _K_RO, d_ro)
    _put(h, eo, _K_R, d_r)
    _put(h, eo, _K_ATT, d_th)
    _put(h, eo, _K_TRNPOS_F, d_f)
    _put(h, eo, _K_TRNPOS_E, d_e)
    _put(h, eo, _K_TRNPOS_B, d_b)
    _put(h, eo, _K_MAP, d_m)
    return z, h


@njit(cache=True)
def starcam_truth_rows(x_full, q_l_sc):
    """Star-camera output (noise-free) and H (3 x 84) from the 85-element truth state.

    H maps the truth error state to the output's small rotation (star-camera axes);
    nonzero blocks: ``theta`` and ``starcam_eps`` (B15 at zero misalignment).
    """
    return _starcam_rows(x_full, _TRUTH_FO, _TRUTH_EO, _N_TRUTH, q_l_sc)


@njit(cache=True)
def starcam_nav_rows(x_full, q_l_sc):
    """As :func:`starcam_truth_rows` from the 82-element navigation state; H is 3 x 81."""
    return _starcam_rows(x_full, _NAV_FO, _NAV_EO, _N_NAV, q_l_sc)


@njit(cache=True)
def altimeter_truth_rows(x_full, h_terrain, rho_moon):
    """Altimeter prediction (1,) and H (1 x 84) from the truth state (eq. 32, B17)."""
    return _altimeter_rows(x_full, _TRUTH_FO, _TRUTH_EO, _N_TRUTH, h_terrain, rho_moon)


@njit(cache=True)
def altimeter_nav_rows(x_full, h_terrain, rho_moon):
    """Altimeter prediction (1,) and H (1 x 81) from the navigation state (eq. 32, B17)."""
    return _altimeter_rows(x_full, _NAV_FO, _NAV_EO, _N_NAV, h_terrain, rho_moon)


@njit(cache=True)
def velocimeter_truth_rows(x_full, T_l_vel, omega_moon):
    """Velocimeter prediction (3,) and H (3 x 84) from the truth state (eq. 34, B8)."""
    return _velocimeter_rows(x_full, _TRUTH_FO, _TRUTH_EO, _N_TRUTH, T_l_vel, omega_moon)


@njit(cache=True)
def velocimeter_nav_rows(x_full, T_l_vel, omega_moon):
    """Velocimeter prediction (3,) and H (3 x 81) from the navigation state (eq. 34, B8)."""
    return _velocimeter_rows(x_full, _NAV_FO, _NAV_EO, _N_NAV, T_l_vel, omega_moon)


@njit(cache=True)
def trn_angles_truth_rows(x_full, dr_l_i, T_s_i, T_l_trn):
    """TRN focal-plane prediction (2,) and H (2 x 84) from the truth state (eq. 36, B12)."""
    return _trn_angles_rows(x_full, _TRUTH_FO, _TRUTH_EO, _N_TRUTH, dr_l_i, T_s_i, T_l_trn)


@njit(cache=True)
def trn_angles_nav_rows(x_full, dr_l_i, T_s_i, T_l_trn):
    """TRN focal-plane prediction (2,) and H (2 x 81) from the navigation state."""
    return _trn_angles_rows(x_full, _NAV_FO, _NAV_EO, _N_NAV, dr_l_i, T_s_i, T_l_trn)


@njit(cache=True)
def trn_position_truth_rows(x_full, dr_l_i, T_s_i, T_l_trn):
    """TRN position prediction (3,) and H (3 x 84) from the truth state (eq. 39, B10)."""
    return _trn_position_rows(x_full, _TRUTH_FO, _TRUTH_EO, _N_TRUTH, dr_l_i, T_s_i, T_l_trn)


@njit(cache=True)
def trn_position_nav_rows(x_full, dr_l_i, T_s_i, T_l_trn):
    """TRN position prediction (3,) and H (3 x 81) from the navigation state."""
    return _trn_position_rows(x_full, _NAV_FO, _NAV_EO, _N_NAV, dr_l_i, T_s_i, T_l_trn)
