"""The Monte Carlo run kernel: truth, sensors, onboard EKF and control, one tick at a time.

:func:`_run_kernel` flies one closed-loop run from a :class:`RunState` up to a tick; it
takes only the arrays and scalars :func:`truth_sim.simulator.prepare` packs once per
scenario (the named tuples below) and the run's generators, one per error source
(:data:`lunarnav.sources.STREAMS`; each draw's source: :data:`_TICK_STREAMS`). This module
also defines the run's output columns, residual and touchdown records and status codes.

Clock and rates (integer master clock, ``flight_sw.schedule``)
--------------------------------------------------------------
* tick = one IMU step (``simulation.imu_step``, 0.1 s, equal to the nominal's record
  step); control, IMU sampling and navigation propagation run every tick;
* the truth rotation (quaternion and Euler's equation, eqs. 10-11) is integrated by RK4
  at ``simulation.dynamics_step`` (0.02 s, 50 steps per second against the 1 rad/s
  attitude loop) with the torque held over the tick and a fresh random angular
  acceleration sample (variance ``S_alpha / h``) per step;
* the truth translation (eq. 9) is one RK4 step per tick of gravity plus the
  non-gravitational acceleration held in *inertial* axes over the tick (the thrust of
  eq. 20 evaluated with the attitude at the start of the tick: zero-order hold of the
  control, the same sampling the nominal and the IMU model use), plus ``eps_grav``
  and the random acceleration ``w_a`` (variance ``S_a / dt``);
* the sensor and actuator parameters and the environment states step exactly
  (``phi = exp(-dt/tau)``, ``q = sigma^2 (1 - phi^2)``; the gravity error with
  ``tau = d/|v_i|``, the altimeter terrain with ``tau = d/|v_rel|``), the map tier is
  redrawn at ``schedule.map_near_tick`` and the terrain sigma switches at
  ``schedule.terrain_near_tick``;
* IMU increments (eqs. 26-29): :func:`truth_sim.imu.imu_increments_into` over the
  tick's attitude change (the accelerometer is not sampled while the navigation does not
  use it, in coast);
* measurements at their schedule ticks, after the propagation to that tick.

Flight software per tick: control (eqs. 63-65) from the estimate at the start of the
tick, with the nominal thrust acceleration and the nominal torque as feed-forward; the
attitude loop's rate term compares the compensated gyro rate of the last tick with the
nominal mean rate over the same tick; navigation propagation with the compensated IMU
increments; covariance propagation and updates as in :mod:`flight_sw.ekf`.
"""

import math
from collections import namedtuple

import numpy as np
from numba import njit

from flight_sw.control import control_into
from flight_sw.ekf import (altimeter_update_inplace, band_sigma, propagate_covariance,
                           starcam_update_inplace, trn_angles_update_inplace,
                           trn_position_update_inplace, velocimeter_update_inplace)
from flight_sw.navigation import compensate_into, propagate_nav_into
from flight_sw.schedule import (ALTIMETER, MAX_ROWS, MEAS_DIM, STARCAM, TRN_ANGLES, TRN_POSITION,
                                VELOCIMETER)
from lunarnav.constants import GM_MOON, J2_MOON, OMEGA_MOON, R_J2_MOON, RHO_MOON
from lunarnav.frames import lvlh_dcm, relative_speed, relative_velocity, site_dcm
from lunarnav.models.integrators import rk4_translational_into
from lunarnav.models.markov import distance_rate, markov_distance_step, markov_step_into
from lunarnav.models.measurements import (LANDMARK_BELOW, LANDMARK_BORESIGHT, altimeter,
                                          starcam_quat, trn_angles, trn_landmark, trn_position,
                                          velocimeter)
from lunarnav.rotations import attitude_error, dcm_apply_into
from lunarnav.sources import PARAM_SOURCE, SENSOR_NOISE, STREAM
from lunarnav.states import (N_PARAM, NAV, NAV_FULL, PARAM_BLOCKS, PARAM_GROUPS, TRUTH_FULL,
                             param_offset)
from truth_sim.actuators import actuator_into
from truth_sim.dynamics import rotational_rk4_step
from truth_sim.imu import imu_increments_into

# ---------------------------------------------------------------- layout constants
_T_RO, _T_R, _T_V, _T_Q, _T_W = (TRUTH_FULL[b].start for b in ("r_o", "r", "v", "q", "omega"))
_T_P = TRUTH_FULL["params"].start
_T_MAP = TRUTH_FULL["eps_map"].start
_T_GRAV = TRUTH_FULL["eps_grav"].start
_N_P = NAV_FULL["params"].start
_N_MAP = NAV_FULL["eps_map"].start
_E_MAP = NAV["eps_map"].start
_P_ACC = param_offset("accel_f")
_P_GYR = param_offset("gyro_f")
_P_VEL = param_offset("vel_f")
_P_TRNPOS = param_offset("trnpos_f")
_P_TRNANG = param_offset("trnang_eps")
#: The TRN instruments' error parameters (trnpos f, eps, b; trnang eps): one contiguous
#: range of the 63 parameters, carried by the truth at unit sigma (see :func:`prepare`).
_P_TRN0, _P_TRN1 = _P_TRNPOS, _P_TRNANG + 3
assert param_offset("trnpos_b") + 3 == _P_TRNANG and _P_TRN1 - _P_TRN0 == 12
_E_P = NAV["params"].start
_P_SC = param_offset("starcam_eps")
_P_ALT_F = param_offset("alt_f")
_P_ALT_B = param_offset("alt_b")
_P_TERR = param_offset("alt_terrain")
_P_THR = param_offset("thrust_f")
_P_TRQ = param_offset("torque_f")
assert (_T_P, _T_MAP, _T_GRAV, _N_P, _N_MAP, _E_MAP) == (16, 79, 82, 13, 76, 75)
#: Per-tick standard normal draws, in order: thrust noise (3), torque noise (3), w_a (3),
#: accelerometer (3), gyro (3), parameters (63), eps_map and eps_grav (6), then the
#: random angular acceleration of each dynamics step (3 per step).
_Z_PARAMS = 15
_Z_ENV = _Z_PARAMS + N_PARAM
_Z_ALPHA = _Z_ENV + (TRUTH_FULL["eps_grav"].stop - TRUTH_FULL["eps_map"].start)
assert _Z_ALPHA == 84


def _param_streams():
    """The stream (index in STREAMS) of each of the N_PARAM parameter states, in order."""
    size = dict(PARAM_BLOCKS)
    out = sorted((param_offset(b) + i, STREAM[PARAM_SOURCE[group]])
                 for group, blocks in PARAM_GROUPS.items() for b in blocks for i in range(size[b]))
    assert [k for k, _ in out] == list(range(N_PARAM))
    return [s for _, s in out]


def _segments(streams):
    """``((start, stop, stream), ...)``: the runs of equal streams in ``streams``."""
    segs = []
    for i, k in enumerate(streams):
        if segs and segs[-1][2] == k:
            segs[-1][1] = i + 1
        else:
            segs.append([i, i + 1, k])
    return tuple(tuple(g) for g in segs)


#: The stream of each per-tick draw below ``_Z_ALPHA`` (the angular accelerations after it
#: are ``attitude_disturbance``'s), as ``(start, stop, stream)`` runs: thrust and torque
#: noise from ``actuators``, w_a from ``nongrav``, the IMU's from ``accel_noise`` and
#: ``gyro_noise``, each parameter's driving noise from its group's source, eps_map's and
#: eps_grav's from ``map`` and ``gravity``.
_TICK_STREAMS = _segments([STREAM["actuators"]] * 6 + [STREAM["nongrav"]] * 3
                          + [STREAM["accel_noise"]] * 3 + [STREAM["gyro_noise"]] * 3
                          + _param_streams() + [STREAM["map"]] * 3 + [STREAM["gravity"]] * 3)
assert _TICK_STREAMS[-1][1] == _Z_ALPHA
_S_ALPHA = STREAM["attitude_disturbance"]
_S_MAP = STREAM["map"]
_S_SC = STREAM[SENSOR_NOISE["star_camera"]]
_S_ALT = STREAM[SENSOR_NOISE["altimeter"]]
_S_VEL = STREAM[SENSOR_NOISE["velocimeter"]]
_S_TRNPOS = STREAM[SENSOR_NOISE["trn_position"]]
_S_TRNANG = STREAM[SENSOR_NOISE["trn_angles"]]

#: Status codes of a run.
STATUS_OK, STATUS_NONFINITE, STATUS_DIVERGED, STATUS_COVARIANCE, STATUS_EXCEPTION = 0, 1, 2, 3, 4
STATUS_TEXT = {STATUS_OK: "ok", STATUS_NONFINITE: "non-finite state or covariance",
               STATUS_DIVERGED: "navigation error above the divergence limit",
               STATUS_COVARIANCE: "covariance lost positive diagonal",
               STATUS_EXCEPTION: "exception"}
#: Navigation position error (m) above which a run is declared diverged.
DIVERGENCE_LIMIT_M = 1.0e6


def _vec(prefix, comps):
    return [f"{prefix}_{c}" for c in comps]


_XYZ = ("x", "y", "z")
_LV = ("dr", "cr", "alt")
_LVV = ("vdr", "vcr", "valt")
#: Columns of the per-run output table (one row per output time), all float64.
#: Frames: inertial (``_x.._z``), LVLH of the nominal (``dr`` downrange, ``cr``
#: cross-track, ``alt`` altitude; ``v..`` their rates), body (``att_``). Errors are
#: estimate minus truth; dispersions truth minus nominal; ``sig_*`` onboard 1-sigma;
#: ``cov_rv_ij`` the onboard position/velocity covariance (inertial, upper triangle).
OUTPUT_COLUMNS = tuple(
    ["t"] + _vec("r", _XYZ) + _vec("v", _XYZ) + _vec("q", ("x", "y", "z", "w"))
    + _vec("r_hat", _XYZ) + _vec("v_hat", _XYZ) + _vec("q_hat", ("x", "y", "z", "w"))
    + _vec("err_r", _XYZ) + _vec("err_v", _XYZ)
    + _vec("err", _LV) + _vec("err", _LVV) + _vec("err_att", _XYZ) + _vec("err_rel", _LV)
    + _vec("disp", _LV) + _vec("disp", _LVV) + _vec("disp_att", _XYZ)
    + _vec("sig", _LV) + _vec("sig", _LVV) + _vec("sig_att", _XYZ) + _vec("sig_rel", _LV)
    + [f"cov_rv_{i}{j}" for i in range(6) for j in range(i, 6)])
N_OUTPUT_COLUMNS = len(OUTPUT_COLUMNS)
assert N_OUTPUT_COLUMNS == 81
#: Groups of output columns a campaign may keep (``lunarnav mc --outputs``); ``t`` is always
#: kept. Every other column is in exactly one group.
OUTPUT_GROUPS = {
    "truth": tuple(_vec("r", _XYZ) + _vec("v", _XYZ) + _vec("q", ("x", "y", "z", "w"))),
    "estimate": tuple(_vec("r_hat", _XYZ) + _vec("v_hat", _XYZ)
                      + _vec("q_hat", ("x", "y", "z", "w"))),
    "nav_error": tuple(_vec("err_r", _XYZ) + _vec("err_v", _XYZ) + _vec("err", _LV)
                       + _vec("err", _LVV) + _vec("err_att", _XYZ)),
    "rel_error": tuple(_vec("err_rel", _LV)),
    "dispersion": tuple(_vec("disp", _LV) + _vec("disp", _LVV) + _vec("disp_att", _XYZ)),
    "filter_sigma": tuple(_vec("sig", _LV) + _vec("sig", _LVV) + _vec("sig_att", _XYZ)
                          + _vec("sig_rel", _LV)),
    "filter_cov": tuple(f"cov_rv_{i}{j}" for i in range(6) for j in range(i, 6)),
}
assert sorted(c for g in OUTPUT_GROUPS.values() for c in g) == sorted(OUTPUT_COLUMNS[1:])
_M, _MPS, _RAD = ("m",) * 3, ("m/s",) * 3, ("rad",) * 3
#: SI unit of each output column ("1": a quaternion component).
OUTPUT_UNITS = dict(zip(OUTPUT_COLUMNS, (
    ("s",) + _M + _MPS + ("1",) * 4 + _M + _MPS + ("1",) * 4 + _M + _MPS
    + _M + _MPS + _RAD + _M + _M + _MPS + _RAD + _M + _MPS + _RAD + _M
    + tuple({0: "m^2", 1: "m^2/s", 2: "m^2/s^2"}[(i >= 3) + (j >= 3)]
            for i in range(6) for j in range(i, 6)))))
assert len(OUTPUT_UNITS) == N_OUTPUT_COLUMNS
#: Columns of a run's filter residual record (one row per scheduled measurement, the
#: optional output group ``residuals``): the onboard NIS, the innovation ``z - z_hat``
#: (``nu_0 ..``, one per row of the sensor with the most rows, MAX_ROWS) and the upper
#: triangle of the onboard innovation covariance ``S = H P H^T + R`` before the update
#: (``s_ab``), in the sensor's measurement units; the rows a sensor does not have, and
#: every field of a skipped update, are NaN.
_MAX_ROWS = MAX_ROWS
assert _MAX_ROWS <= 10, "the residual columns s_ab take one digit per row index"
RESIDUAL_COLUMNS = (("nis",) + tuple(f"nu_{a}" for a in range(_MAX_ROWS))
                    + tuple(f"s_{a}{b}" for a in range(_MAX_ROWS) for b in range(a, _MAX_ROWS)))
N_RESIDUAL_COLUMNS = len(RESIDUAL_COLUMNS)
_INFO = _MAX_ROWS * (1 + _MAX_ROWS)
#: The touchdown record of a run (:func:`touchdown_into`), SI units: time ``t`` (s from
#: deorbit), ``extrapolated`` (1: the run ended above the ground and the touchdown is
#: extrapolated at its final surface-relative velocity, 0: the kernel saw the crossing),
#: ``descent_rate`` (m/s, down positive) and ``horizontal_speed`` (m/s) relative to the
#: surface, ``tilt`` (rad, body x axis from the site's vertical), ``rate`` (rad/s, body
#: rate norm), ``miss_dr`` / ``miss_cr`` (m, truth position minus the true site, downrange
#: and cross-track of the nominal's LVLH at landing) and ``err_rel_dr`` / ``err_rel_cr`` /
#: ``err_rel_alt`` (m, site-relative navigation error, same axes).
TOUCHDOWN_COLUMNS = ("t", "extrapolated", "descent_rate", "horizontal_speed", "tilt", "rate",
                     "miss_dr", "miss_cr", "err_rel_dr", "err_rel_cr", "err_rel_alt")
N_TOUCHDOWN_COLUMNS = len(TOUCHDOWN_COLUMNS)
#: The unit of each touchdown column.
TOUCHDOWN_UNITS = dict(zip(TOUCHDOWN_COLUMNS, ("s", "1", "m/s", "m/s", "rad", "rad/s", "m", "m",
                                               "m", "m", "m")))

# ---------------------------------------------------------------- kernel inputs
#: Nominal arrays on the tick grid (n+1 rows): state, ZOH thrust, attitude, feed-forward,
#: site, and ``a_lim`` (n+1, 2) the thrust acceleration at the vehicle's minimum and
#: maximum throttle on the nominal's mass (the actuator's saturation, :func:`prepare`).
NominalArrays = namedtuple("NominalArrays", "r v a q w_prev tff site a_lim")
#: Schedule arrays: per-interval flags (n,), events, outputs, covariance epochs (n+1,).
#: ``trn_start_tick``: the tick before the first TRN measurement (-1 without one).
ScheduleArrays = namedtuple("ScheduleArrays",
                            "accel_on thrusting meas_tick meas_sensor out_tick cov_epoch "
                            "map_near_tick terrain_near_tick trn_start_tick")
#: Truth models: Markov steps, noise densities, inertia, measurement noise, true mounts.
TruthArrays = namedtuple("TruthArrays",
                         "p_phi p_sq terrain_d terrain_far terrain_near env_sigma env_d "
                         "map_near psd inertia inertia_inv sc_sig vel_sig trnpos_sig trnang_sig "
                         "alt_edges alt_sig q_l_sc T_l_vel T_l_trnpos T_l_trnang trn_scale")
#: Order of the truth's white-noise densities in ``TruthArrays.psd``.
PSD_ORDER = ("nongrav", "angular", "accel", "gyro", "thrust", "torque")
#: Flight-software models: rates, Markov variances, densities, measurement variances.
FilterArrays = namedtuple("FilterArrays",
                          "inv_tau inv_d var_m terrain_d terrain_near_var map_near_var s_a "
                          "s_accel s_gyro sc_var vel_var trnpos_var trnang_var alt_edges alt_sig")
#: Flight-software geometry (its copy of the mounts), gains and constants; ``saturate``:
#: the engine keeps to its throttle range (``vehicle.throttle_saturation``).
GeometryArrays = namedtuple("GeometryArrays",
                            "q_l_sc T_l_vel T_l_trnpos T_l_trnang K_r K_v K_th K_w site_lat "
                            "site_lon moon_step dt n_sub saturate")
#: The state a run carries from one tick to the next (:func:`initial_state`), changed in
#: place by the kernel: truth ``x``, estimate ``xh``, covariance ``p``, the filter's Markov
#: rates and variances as the tiers change them, the covariance segment (start estimate,
#: summed IMU increments), the last compensated gyro rate, the truth's map sigmas,
#: ``terrain`` (1,) its terrain sigma, ``touchdown`` (TOUCHDOWN_COLUMNS) the touchdown
#: record (NaN until the truth's altitude above the site's sphere first crosses zero),
#: ``counters`` (6,) int64: segment start tick, next
#: measurement, next output, next tick to fly, ticks whose thrust command was above the
#: maximum throttle, ticks below the minimum.
RunState = namedtuple("RunState", "x xh p inv_tau var_m seg_x acc_dv acc_dth w_meas map_sig_t "
                                  "terrain counters touchdown")


# ---------------------------------------------------------------- kernel helpers
@njit(cache=True)
def _normals(rng, n):
    z = np.empty(n)
    for i in range(n):
        z[i] = rng.standard_normal()
    return z


@njit(cache=True)
def _mv3(a, x):
    out = np.empty(3)
    for i in range(3):
        out[i] = a[i, 0] * x[0] + a[i, 1] * x[1] + a[i, 2] * x[2]
    return out


@njit(cache=True)
def _mtv3_into(a, x, out):
    """``out = a^T x`` for a 3x3 ``a``."""
    x0, x1, x2 = x[0], x[1], x[2]
    for i in range(3):
        out[i] = a[0, i] * x0 + a[1, i] * x1 + a[2, i] * x2


@njit(cache=True)
def _norm3(x):
    return math.sqrt(x[0] * x[0] + x[1] * x[1] + x[2] * x[2])


@njit(cache=True)
def _lvlh_sigma(p, i0, T):
    """1-sigma in LVLH of the 3x3 block of ``p`` at (i0, i0), inertial -> LVLH with T."""
    out = np.empty(3)
    for a in range(3):
        s = 0.0
        for i in range(3):
            for j in range(3):
                s += T[a, i] * p[i0 + i, i0 + j] * T[a, j]
        out[a] = math.sqrt(max(s, 0.0))
    return out


@njit(cache=True)
def _record(row, t, x, xh, p, r_nom, v_nom, q_nom):
    """Fill one output row (OUTPUT_COLUMNS order)."""
    T = lvlh_dcm(r_nom, v_nom)
    row[0] = t
    for i in range(3):
        row[1 + i] = x[_T_R + i]
        row[4 + i] = x[_T_V + i]
        row[11 + i] = xh[3 + i]
        row[14 + i] = xh[6 + i]
    for i in range(4):
        row[7 + i] = x[_T_Q + i]
        row[17 + i] = xh[9 + i]
    er = xh[3:6] - x[_T_R:_T_R + 3]
    ev = xh[6:9] - x[_T_V:_T_V + 3]
    erel = (xh[3:6] - xh[0:3]) - (x[_T_R:_T_R + 3] - x[_T_RO:_T_RO + 3])
    ea = attitude_error(xh[9:13].copy(), x[_T_Q:_T_Q + 4].copy())
    dr = x[_T_R:_T_R + 3] - r_nom
    dv = x[_T_V:_T_V + 3] - v_nom
    da = attitude_error(x[_T_Q:_T_Q + 4].copy(), q_nom)
    er_l = _mv3(T, er)
    ev_l = _mv3(T, ev)
    erel_l = _mv3(T, erel)
    dr_l = _mv3(T, dr)
    dv_l = _mv3(T, dv)
    sr = _lvlh_sigma(p, 3, T)
    sv = _lvlh_sigma(p, 6, T)
    # relative position covariance: P_rr + P_oo - P_ro - P_or
    prel = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            prel[i, j] = p[3 + i, 3 + j] + p[i, j] - p[3 + i, j] - p[i, 3 + j]
    srel = _lvlh_sigma(prel, 0, T)
    for i in range(3):
        row[21 + i] = er[i]
        row[24 + i] = ev[i]
        row[27 + i] = er_l[i]
        row[30 + i] = ev_l[i]
        row[33 + i] = ea[i]
        row[36 + i] = erel_l[i]
        row[39 + i] = dr_l[i]
        row[42 + i] = dv_l[i]
        row[45 + i] = da[i]
        row[48 + i] = sr[i]
        row[51 + i] = sv[i]
        row[54 + i] = math.sqrt(max(p[9 + i, 9 + i], 0.0))
        row[57 + i] = srel[i]
    c = 60
    for i in range(6):
        for j in range(i, 6):
            row[c] = p[3 + i, 3 + j]
            c += 1


@njit(cache=True)
def _residual_row(row, nis, info, m):
    """One RESIDUAL_COLUMNS row from an update's NIS and its ``info`` buffer
    (:func:`flight_sw.ekf.ekf_update_inplace`: ``m`` innovations, then ``S`` row-major)."""
    row[0] = nis
    c = 1 + _MAX_ROWS
    for a in range(_MAX_ROWS):
        if a < m:
            row[1 + a] = info[a]
        for b in range(a, _MAX_ROWS):
            if b < m:
                row[c] = info[m + m * a + b]
            c += 1


@njit(cache=True)
def _site_altitude(x):
    """The truth's altitude above the sphere through the true landing site (m)."""
    return _norm3(x[_T_R:_T_R + 3]) - _norm3(x[_T_RO:_T_RO + 3])


@njit(cache=True)
def touchdown_into(out, t, extrapolated, r, v, ro, q, w, xh, om, T):
    """Fill a TOUCHDOWN_COLUMNS record from the truth at touchdown (position ``r``,
    velocity ``v``, true site ``ro``, inertial; attitude ``q``, body rate ``w``), the
    estimate ``xh`` (82,), the Moon's rate ``om`` and ``T`` the LVLH axes of the report."""
    ron = _norm3(ro)
    up = np.empty(3)
    for i in range(3):
        up[i] = ro[i] / ron
    v_rel = relative_velocity(r, v, om)
    vu = v_rel[0] * up[0] + v_rel[1] * up[1] + v_rel[2] * up[2]
    vh = np.empty(3)
    for i in range(3):
        vh[i] = v_rel[i] - vu * up[i]
    ex = np.zeros(3)
    ex[0] = 1.0
    bx = np.empty(3)
    dcm_apply_into(q, ex, True, bx)
    c = (bx[0] * up[0] + bx[1] * up[1] + bx[2] * up[2]) / _norm3(bx)
    d = np.empty(3)
    e = np.empty(3)
    for i in range(3):
        d[i] = r[i] - ro[i]
        e[i] = (xh[3 + i] - xh[i]) - d[i]
    miss = _mv3(T, d)
    err = _mv3(T, e)
    out[0] = t
    out[1] = extrapolated
    out[2] = -vu
    out[3] = _norm3(vh)
    out[4] = math.acos(min(1.0, max(-1.0, c)))
    out[5] = _norm3(w)
    out[6] = miss[0]
    out[7] = miss[1]
    for i in range(3):
        out[8 + i] = err[i]


@njit(cache=True)
def _check(xh, x, p):
    for i in range(xh.shape[0]):
        if not np.isfinite(xh[i]):
            return STATUS_NONFINITE
    for i in range(x.shape[0]):
        if not np.isfinite(x[i]):
            return STATUS_NONFINITE
    for i in range(p.shape[0]):
        if not np.isfinite(p[i, i]):
            return STATUS_NONFINITE
        if p[i, i] < 0.0:
            return STATUS_COVARIANCE
    e = 0.0
    for i in range(3):
        e += (xh[3 + i] - x[_T_R + i]) ** 2
    if math.sqrt(e) > DIVERGENCE_LIMIT_M:
        return STATUS_DIVERGED
    return STATUS_OK


# ---------------------------------------------------------------- the run kernel
# One function of about 230 lines, on purpose: its sections (truth tick, navigation
# propagation, covariance segment, tier switch, one block per measurement update) were
# split twice into numba functions of their own, bit-identical both times but 6-14 % slower
# per run (0.270-0.300 s against 0.255-0.264 s), with and without ``inline="always"``. The
# equations it evaluates are each one shared function (docs/architecture.md); what stays
# inline is the loop that calls them, in the order of the paper's Fig. 1.
@njit(cache=True)
def _run_kernel(nom, sch, tru, flt, geo, st, rngs, n_run, out, counts, res):
    """Fly one closed-loop run from the state ``st`` (a :class:`RunState`, changed in
    place) up to tick ``n_run``; returns ``(status, tick)``.

    ``out`` (n_out, 81) receives the OUTPUT_COLUMNS rows at ``sch.out_tick``;
    ``counts`` (sensors, 2) the processed / skipped updates per sensor code (added to;
    :func:`flight_sw.schedule.update_counts`); ``res``
    (n_meas, 10) the RESIDUAL_COLUMNS row of each measurement (by its index in
    ``sch.meas_tick``), or nothing when it has no rows.
    At the start of tick ``sch.trn_start_tick`` the TRN parameters of the filter are set
    to their steady state (:func:`prepare`).
    """
    dt = geo.dt
    n_sub = geo.n_sub
    h = dt / n_sub
    mu, j2, r_ref, om, rho = GM_MOON, J2_MOON, R_J2_MOON, OMEGA_MOON, RHO_MOON
    x = st.x
    xh = st.xh
    p = st.p
    inv_tau = st.inv_tau
    var_m = st.var_m
    work = np.zeros((10, 4))
    q_t = np.empty(4)
    q0 = np.empty(4)
    w_t = np.empty(3)
    w_al = np.empty(3)
    r0 = np.empty(3)
    v0 = np.empty(3)
    n_draw = _Z_ALPHA + 3 * n_sub
    zb = np.empty(n_draw)
    # work buffers of the tick loop (no allocation per tick)
    a_com_l = np.zeros(3)
    t_com = np.empty(3)
    a_thr_l = np.zeros(3)
    tq = np.empty(3)
    a_ng_i = np.empty(3)
    imu_work = np.empty(6)
    nz_acc = np.empty(3)
    nz_gyr = np.empty(3)
    dv_m = np.zeros(3)
    dth_m = np.empty(3)
    rate = np.empty(3)
    ro1 = np.empty(3)
    nz3 = np.empty(3)
    psd = tru.psd  # PSD_ORDER
    sq_a = np.sqrt(psd[0] / dt)
    sq_alpha = np.sqrt(psd[1] / h)
    sq_acc = np.sqrt(psd[2] / dt)
    sq_gyr = np.sqrt(psd[3] / dt)
    sq_thr = np.sqrt(psd[4] / dt)
    sq_trq = np.sqrt(psd[5] / dt)
    terrain_sig = st.terrain[0]
    map_sig_t = st.map_sig_t
    w_meas = st.w_meas
    seg_x = st.seg_x
    acc_dv = st.acc_dv
    acc_dth = st.acc_dth
    seg_start, imeas, iout, k0 = st.counters[0], st.counters[1], st.counters[2], st.counters[3]
    n_max, n_min = st.counters[4], st.counters[5]
    td = st.touchdown
    T_land = lvlh_dcm(nom.r[nom.r.shape[0] - 1], nom.v[nom.v.shape[0] - 1])
    h_prev = _site_altitude(x)
    ro0 = np.empty(3)
    r_td = np.empty(3)
    v_td = np.empty(3)
    ro_td = np.empty(3)
    n_meas = sch.meas_tick.shape[0]
    n_out = sch.out_tick.shape[0]
    trn_b = np.empty(_P_TRN1 - _P_TRN0)
    info = np.empty(_INFO)
    keep_res = res.shape[0] > 0
    if k0 == 0:
        while imeas < n_meas and sch.meas_tick[imeas] < 1:
            imeas += 1
        if iout == 0 and n_out > 0 and sch.out_tick[0] == 0:
            _record(out[0], 0.0, x, xh, p, nom.r[0], nom.v[0], nom.q[0])
            iout = 1
    for k in range(k0, n_run):
        # ------------------------------------------------ TRN parameters before the first fix
        if k == sch.trn_start_tick:
            for jj in range(_P_TRN0, _P_TRN1):
                e = _E_P + jj
                var_m[jj] = flt.var_m[jj]
                xh[_N_P + jj] = 0.0
                for j in range(p.shape[0]):
                    p[e, j] = 0.0
                    p[j, e] = 0.0
                p[e, e] = flt.var_m[jj]
        thr = sch.thrusting[k]
        ua = sch.accel_on[k]
        # ------------------------------------------------ flight software: control
        control_into(nom.r[k], nom.v[k], nom.a[k], nom.q[k], nom.w_prev[k], xh, w_meas, geo.K_r,
                     geo.K_v, geo.K_th, geo.K_w, thr, a_com_l, t_com)
        for i in range(3):
            t_com[i] += nom.tff[k, i]
        if thr:  # the engine's throttle range (the command's magnitude, its direction kept)
            a_mag = _norm3(a_com_l)
            a_to = a_mag
            if a_mag > nom.a_lim[k, 1]:
                n_max += 1
                a_to = nom.a_lim[k, 1]
            elif 0.0 < a_mag < nom.a_lim[k, 0]:
                n_min += 1
                a_to = nom.a_lim[k, 0]
            if geo.saturate and a_to != a_mag:
                for i in range(3):
                    a_com_l[i] *= a_to / a_mag
        # ------------------------------------------------ truth: noise of this tick
        for seg in _TICK_STREAMS:
            g = rngs[seg[2]]
            for i in range(seg[0], seg[1]):
                zb[i] = g.standard_normal()
        g = rngs[_S_ALPHA]
        for i in range(_Z_ALPHA, n_draw):
            zb[i] = g.standard_normal()
        # ------------------------------------------------ truth: actuators (eqs. 18-23)
        pt = x[_T_P:_T_P + N_PARAM]
        if thr:
            for i in range(3):
                nz3[i] = sq_thr * zb[i]
            actuator_into(a_com_l, pt, _P_THR, nz3, a_thr_l)
        else:
            a_thr_l[:] = 0.0
        for i in range(3):
            nz3[i] = sq_trq * zb[3 + i]
        actuator_into(t_com, pt, _P_TRQ, nz3, tq)
        for i in range(4):
            q0[i] = x[_T_Q + i]
            q_t[i] = q0[i]
        dcm_apply_into(q0, a_thr_l, True, a_ng_i)
        for i in range(3):
            a_ng_i[i] += sq_a * zb[6 + i]
            w_t[i] = x[_T_W + i]
        # ------------------------------------------------ truth: rotation substeps
        for j in range(n_sub):
            for i in range(3):
                w_al[i] = sq_alpha * zb[_Z_ALPHA + 3 * j + i]
            rotational_rk4_step(q_t, w_t, tq, tru.inertia, tru.inertia_inv, w_al, h, work)
        # ------------------------------------------------ truth: IMU (eqs. 26-29)
        for i in range(3):
            nz_acc[i] = sq_acc * zb[9 + i]
            nz_gyr[i] = sq_gyr * zb[12 + i]
        imu_increments_into(q0, q_t, a_ng_i, pt, _P_ACC, _P_GYR, nz_acc, nz_gyr, dt, ua, imu_work,
                            dv_m, dth_m)
        # ------------------------------------------------ truth: translation, site, Markov
        for i in range(3):
            r0[i] = x[_T_R + i]
            v0[i] = x[_T_V + i]
            ro0[i] = x[_T_RO + i]
            a_ng_i[i] += x[_T_GRAV + i]
        speed = _norm3(v0)
        v_rel = relative_speed(r0, v0, om)
        rk4_translational_into(r0, v0, a_ng_i, dt, mu, j2, r_ref, x[_T_R:_T_R + 3],
                               x[_T_V:_T_V + 3])
        _mtv3_into(geo.moon_step, x[_T_RO:_T_RO + 3], ro1)
        for i in range(3):
            x[_T_RO + i] = ro1[i]
            x[_T_W + i] = w_t[i]
        for i in range(4):
            x[_T_Q + i] = q_t[i]
        markov_step_into(x[_T_P:_T_P + N_PARAM], tru.p_phi, tru.p_sq, zb[_Z_PARAMS:_Z_ENV],
                         x[_T_P:_T_P + N_PARAM])
        # terrain: tau = d / |v_rel|; map and gravity errors: tau = d / |v_i|
        x[_T_P + _P_TERR] = markov_distance_step(x[_T_P + _P_TERR], terrain_sig, tru.terrain_d,
                                                 dt * v_rel, zb[_Z_PARAMS + _P_TERR])
        for i in range(6):
            sg = map_sig_t[i] if i < 3 else tru.env_sigma[i]
            x[_T_MAP + i] = markov_distance_step(x[_T_MAP + i], sg, tru.env_d[i], dt * speed,
                                                 zb[_Z_ENV + i])
        # ------------------------------------------------ flight software: navigation
        inv_tau[_P_TERR] = distance_rate(flt.terrain_d, relative_speed(xh[3:6], xh[6:9], om))
        propagate_nav_into(xh, dv_m, dth_m, dt, inv_tau, flt.inv_d, mu, j2, r_ref, om, ua, xh)
        for i in range(3):
            rate[i] = dth_m[i] / dt
        compensate_into(rate, xh, _N_P + _P_GYR, 1.0, w_meas)
        for i in range(3):
            acc_dv[i] += dv_m[i]
            acc_dth[i] += dth_m[i]
        kk = k + 1
        t = kk * dt
        # ------------------------------------------------ touchdown: the first crossing
        h_now = _site_altitude(x)
        if h_now <= 0.0 < h_prev and np.isnan(td[0]):
            f = h_prev / (h_prev - h_now)     # within the tick, linear
            for i in range(3):
                r_td[i] = r0[i] + f * (x[_T_R + i] - r0[i])
                v_td[i] = v0[i] + f * (x[_T_V + i] - v0[i])
                ro_td[i] = ro0[i] + f * (x[_T_RO + i] - ro0[i])
            touchdown_into(td, (k + f) * dt, 0.0, r_td, v_td, ro_td, x[_T_Q:_T_Q + 4],
                           x[_T_W:_T_W + 3], xh, om, T_land)
        h_prev = h_now
        if sch.cov_epoch[kk]:
            tseg = (kk - seg_start) * dt
            propagate_covariance(p, seg_x, xh, acc_dv / tseg, acc_dth / tseg, tseg, inv_tau,
                                 flt.inv_d, var_m, flt.s_a, flt.s_accel, flt.s_gyro, mu, j2,
                                 r_ref, om, ua)
            seg_x[:] = xh
            seg_start = kk
            acc_dv[:] = 0.0
            acc_dth[:] = 0.0
        # ------------------------------------------------ tier changes
        if kk == sch.map_near_tick:
            z_m = _normals(rngs[_S_MAP], 3)
            for i in range(3):
                map_sig_t[i] = tru.map_near
                x[_T_MAP + i] = tru.map_near * z_m[i]
                xh[_N_MAP + i] = 0.0
                var_m[N_PARAM + i] = flt.map_near_var
                for j in range(p.shape[0]):
                    p[_E_MAP + i, j] = 0.0
                    p[j, _E_MAP + i] = 0.0
                p[_E_MAP + i, _E_MAP + i] = flt.map_near_var
            seg_x[:] = xh
        if kk == sch.terrain_near_tick:
            terrain_sig = tru.terrain_near
            var_m[_P_TERR] = flt.terrain_near_var
        # ------------------------------------------------ measurements
        while imeas < n_meas and sch.meas_tick[imeas] == kk:
            code = sch.meas_sensor[imeas]
            imeas += 1
            pt = x[_T_P:_T_P + N_PARAM]
            if code == TRN_POSITION or code == TRN_ANGLES:
                for i in range(_P_TRN1 - _P_TRN0):     # the TRN errors at their sigmas
                    trn_b[i] = pt[_P_TRN0 + i] * tru.trn_scale[i]
            nis = 0.0
            info[:] = np.nan
            if code == STARCAM:
                nu = tru.sc_sig * _normals(rngs[_S_SC], 3)
                q_m = starcam_quat(x[_T_Q:_T_Q + 4].copy(), tru.q_l_sc,
                                   pt[_P_SC:_P_SC + 3].copy(), nu)
                nis = starcam_update_inplace(xh, p, q_m, geo.q_l_sc, flt.sc_var, info)
            elif code == ALTIMETER:
                zn = _normals(rngs[_S_ALT], 1)
                alt_t = _norm3(x[_T_R:_T_R + 3]) - rho
                z = np.empty(1)
                z[0] = (altimeter(x[_T_R:_T_R + 3].copy(), pt[_P_ALT_F], pt[_P_ALT_B],
                                  pt[_P_TERR], 0.0, rho)
                        + band_sigma(alt_t, tru.alt_edges, tru.alt_sig) * zn[0])
                alt_h = _norm3(xh[3:6]) - rho
                var = np.empty(1)
                var[0] = band_sigma(alt_h, flt.alt_edges, flt.alt_sig) ** 2
                nis = altimeter_update_inplace(xh, p, z, var, rho, info)
            elif code == VELOCIMETER:
                zn = _normals(rngs[_S_VEL], 3)
                z = velocimeter(x[_T_R:_T_R + 3].copy(), x[_T_V:_T_V + 3].copy(),
                                x[_T_Q:_T_Q + 4].copy(), tru.T_l_vel,
                                pt[_P_VEL:_P_VEL + 3].copy(), pt[_P_VEL + 3:_P_VEL + 6].copy(),
                                pt[_P_VEL + 6:_P_VEL + 9].copy(), om) + tru.vel_sig * zn
                nis = velocimeter_update_inplace(xh, p, z, geo.T_l_vel, flt.vel_var, om, info)
            elif code == TRN_POSITION:
                zn = _normals(rngs[_S_TRNPOS], 3)
                T_s_i = site_dcm(t, geo.site_lat, geo.site_lon, om).T.copy()
                dr_l = trn_landmark(xh[3:6].copy(), xh[0:3].copy(), xh[9:13].copy(),
                                    geo.T_l_trnpos, LANDMARK_BELOW, rho)
                z = trn_position(x[_T_R:_T_R + 3].copy(), x[_T_RO:_T_RO + 3].copy(), dr_l, T_s_i,
                                 x[_T_MAP:_T_MAP + 3].copy(), x[_T_Q:_T_Q + 4].copy(),
                                 tru.T_l_trnpos, trn_b[0:3].copy(), trn_b[3:6].copy(),
                                 trn_b[6:9].copy()) + tru.trnpos_sig * zn
                nis = trn_position_update_inplace(xh, p, z, dr_l, T_s_i, geo.T_l_trnpos,
                                                  flt.trnpos_var, info)
            elif code == TRN_ANGLES:
                zn = _normals(rngs[_S_TRNANG], 2)
                T_s_i = site_dcm(t, geo.site_lat, geo.site_lon, om).T.copy()
                dr_l = trn_landmark(xh[3:6].copy(), xh[0:3].copy(), xh[9:13].copy(),
                                    geo.T_l_trnang, LANDMARK_BORESIGHT, rho)
                if np.all(np.isfinite(dr_l)):
                    z = trn_angles(x[_T_R:_T_R + 3].copy(), x[_T_RO:_T_RO + 3].copy(), dr_l,
                                   T_s_i, x[_T_MAP:_T_MAP + 3].copy(), x[_T_Q:_T_Q + 4].copy(),
                                   tru.T_l_trnang, trn_b[9:12].copy()) \
                        + tru.trnang_sig * zn
                    nis = trn_angles_update_inplace(xh, p, z, dr_l, T_s_i, geo.T_l_trnang,
                                                    flt.trnang_var, info)
                else:
                    nis = np.nan
            if np.isfinite(nis):
                counts[code, 0] += 1
            else:
                counts[code, 1] += 1
            if keep_res:
                _residual_row(res[imeas - 1], nis, info, MEAS_DIM[code])
            seg_x[:] = xh
        # ------------------------------------------------ outputs
        if iout < n_out and sch.out_tick[iout] == kk:
            _record(out[iout], t, x, xh, p, nom.r[kk], nom.v[kk], nom.q[kk])
            iout += 1
            status = _check(xh, x, p)
            if status != STATUS_OK:
                _store(st, terrain_sig, seg_start, imeas, iout, kk, n_max, n_min)
                return status, kk
    _store(st, terrain_sig, seg_start, imeas, iout, n_run, n_max, n_min)
    return STATUS_OK, n_run


@njit(cache=True)
def _store(st, terrain_sig, seg_start, imeas, iout, k_next, n_max, n_min):
    """The scalars of a run's state back into ``st`` (the arrays change in place)."""
    st.terrain[0] = terrain_sig
    st.counters[0] = seg_start
    st.counters[1] = imeas
    st.counters[2] = iout
    st.counters[3] = k_next
    st.counters[4] = n_max
    st.counters[5] = n_min
