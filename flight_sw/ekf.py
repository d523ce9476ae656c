"""The onboard 81-state extended Kalman filter (paper eqs. 54-62, model replacement).

State and error state
---------------------
The filter carries the 82-element navigation state of :data:`lunarnav.states.NAV_FULL`
(quaternion ``q_i_l``) and the 81 x 81 covariance ``P`` of its error state in the
:data:`lunarnav.states.NAV` layout, ordered ``[dynamic (12) | Markov (69)]``::

    dx = x_true - x_hat,   q_true = dq(dtheta) (x) q_hat   (dtheta in body axes)

Propagation (eq. 55)
--------------------
The navigation state is propagated at every IMU step by
:func:`flight_sw.navigation.propagate_nav` (eqs. 46-53). The covariance is propagated
over *covariance segments* (:func:`covariance_ticks`: at every measurement, output and
mode-change tick, at most ``coast_ticks`` IMU steps apart in coast and ``burn_ticks``
while the accelerometer is in use) with the Jacobian of :func:`nav_covariance_blocks`
averaged between the estimates at both ends of the segment and evaluated with the mean
IMU outputs over it (the linearized Bortz equation ``dtheta' = -[omega x] dtheta + ...``
is the attitude row of that Jacobian). The blocks are discretized exactly for a model
held constant over the segment by :func:`lunarnav.covariance.discretize`; the Markov
states use ``phi = exp(-dt/tau)``, ``q = sigma^2 (1 - phi^2)``. The coupling of the
environment states to the velocity (``D_ev = -eps v^T/(|v| d)``, about 1e-10 /s) is
dropped, as in the paper's B1, so that the Markov rows stay diagonal.

Process noise: the IMU white noises through the compensation partials (B2, B7) and,
only when the accelerometer is *not* used, the random non-gravitational acceleration
``S_a`` on the velocity (an accelerometer in use senses that acceleration, so it is
not a navigation error then).

Update (eqs. 56-62)
-------------------
``K = P H^T (H P H^T + R)^-1`` by a (Cholesky) solve, Joseph-form covariance on one
triangle of ``P`` with ``W = H P`` built from the nonzero columns of ``H`` only (the
star camera touches 6 of 81), then the
correction ``dx_hat = K (z - z_hat)`` is added to the state: position, velocity,
parameters and environment additively, attitude multiplicatively,
``q_hat+ = dq(dtheta_hat) (x) q_hat-`` (eq. 58). One function per sensor builds the
residual and the sensitivity from the shared measurement models
(:mod:`lunarnav.models.measurements`) and the derived star-camera measurement
(:mod:`flight_sw.starcam`). Each has an ``*_inplace`` variant that updates the state
and covariance in place, returns the NIS and leaves the innovation and its onboard
covariance ``S`` in an ``info`` buffer (the run kernel uses those); the plain functions
return new arrays.
"""

import numpy as np
from numba import njit

from flight_sw.navigation import imu_noise_density, nav_jacobian
from flight_sw.schedule import MAX_ROWS
from flight_sw.starcam import starcam_derived, starcam_prediction
from lunarnav.covariance import (cholesky_solve_rows, innovation_products, joseph_apply, markov_q,
                                 propagate)
from lunarnav.discretize import discretize
from lunarnav.model_arrays import initial_nav_covariance
from lunarnav.models.measurements import (altimeter_nav_rows, trn_angles_nav_rows,
                                          trn_position_nav_rows, velocimeter_nav_rows)
from lunarnav.rotations import dq_small, quat_mul, quat_normalize
from lunarnav.states import NAV, NAV_FULL, N_PARAM, param_offset

#: Dense (kinematic) part of the navigation error state: r_o, r, v, theta.
N_DYN = 12
#: Markov part: 63 parameters then eps_map, eps_grav.
N_MARKOV = NAV.size - N_DYN
_E_V = NAV["v"].start
_F_Q = NAV_FULL["q"].start
_F_P = NAV_FULL["params"].start
_F_SC = NAV_FULL["params"].start + param_offset("starcam_eps")

assert N_MARKOV == 69 and NAV["params"].start == N_DYN
#: Length of the ``info`` buffer of an update of at most MAX_ROWS rows (innovation, then S).
_INFO = MAX_ROWS * (1 + MAX_ROWS)


# ---------------------------------------------------------------- propagation
@njit(cache=True)
def nav_covariance_blocks(x_nav_full, a_mean_l, w_mean_l, inv_tau, inv_d, s_a, s_accel, s_gyro,
                          mu, j2, r_ref, omega_moon, use_accel):
    """Continuous error dynamics of the navigation state in ``[dynamic | Markov]`` blocks.

    Parameters
    ----------
    x_nav_full : (82,) navigation state (NAV_FULL) the Jacobian is evaluated at
    a_mean_l, w_mean_l : (3,) mean accelerometer (m/s^2) and gyro (rad/s) outputs over the
        interval, body axes (uncompensated, as measured)
    inv_tau : (63,) 1/tau of the parameters (1/s), 0 for random constants
    inv_d : (6,) 1/d of eps_map, eps_grav (1/m), 0 for infinite correlation distance
    s_a : (3,) random non-gravitational acceleration density (m^2/s^3), used when
        ``use_accel`` is false
    s_accel, s_gyro : (3,) IMU white-noise densities (m^2/s^3, rad^2/s)
    mu, j2, r_ref, omega_moon : gravity model and Moon spin rate (SI)
    use_accel : bool, accelerometer data in use (eqs. 46-53)

    Returns
    -------
    f_dd : (12, 12) dense block of F_hat (eq. 55, B1, B4-B6)
    f_dp : (12, 69) coupling of the Markov states into the dense block
    lam : (69,) Markov decay rates (-1/tau, -|v|/d), 1/s
    s_dd : (12, 12) white-noise spectral density on the dense block
    """
    d_d, d_p, d_e, diag_p, diag_e, _ = nav_jacobian(x_nav_full, a_mean_l, w_mean_l, inv_tau,
                                                    inv_d, mu, j2, r_ref, omega_moon, use_accel)
    f_dp = np.zeros((N_DYN, N_MARKOV))
    lam = np.empty(N_MARKOV)
    for i in range(N_DYN):
        for j in range(N_PARAM):
            f_dp[i, j] = d_p[i, j]
        for j in range(6):
            f_dp[i, N_PARAM + j] = d_e[i, j]
    for j in range(N_PARAM):
        lam[j] = diag_p[j]
    for j in range(6):
        lam[N_PARAM + j] = diag_e[j]
    s_dd = imu_noise_density(x_nav_full, a_mean_l, w_mean_l, s_accel, s_gyro, use_accel)
    if not use_accel:
        for k in range(3):
            s_dd[_E_V + k, _E_V + k] += s_a[k]
    return d_d, f_dp, lam, s_dd


@njit(cache=True)
def propagate_covariance(p, x_start, x_end, a_mean_l, w_mean_l, dt, inv_tau, inv_d, var_m, s_a,
                         s_accel, s_gyro, mu, j2, r_ref, omega_moon, use_accel):
    """Propagate the 81 x 81 covariance over one segment (eq. 55), in place.

    The blocks of :func:`nav_covariance_blocks` are averaged between ``x_start`` and
    ``x_end`` (the estimates at both ends), then discretized exactly for ``dt`` (s).
    ``var_m`` (69,) holds the steady-state variances of the Markov states (parameters,
    eps_map, eps_grav) that set their discrete noise ``var (1 - phi^2)``. Other
    arguments as :func:`nav_covariance_blocks`.
    """
    f0, c0, l0, s0 = nav_covariance_blocks(x_start, a_mean_l, w_mean_l, inv_tau, inv_d, s_a,
                                           s_accel, s_gyro, mu, j2, r_ref, omega_moon, use_accel)
    f1, c1, l1, s1 = nav_covariance_blocks(x_end, a_mean_l, w_mean_l, inv_tau, inv_d, s_a,
                                           s_accel, s_gyro, mu, j2, r_ref, omega_moon, use_accel)
    f_dd = 0.5 * (f0 + f1)
    f_dp = 0.5 * (c0 + c1)
    lam = 0.5 * (l0 + l1)
    s_dd = 0.5 * (s0 + s1)
    phi_dd, phi_dp, phi_p, q_dd = discretize(f_dd, f_dp, lam, s_dd, dt)
    q_p = markov_q(phi_p, var_m)
    propagate(p, N_DYN, phi_dd, phi_dp, phi_p, q_dd, q_p)


# ---------------------------------------------------------------- update
@njit(cache=True)
def apply_correction(x_nav_full, dx):
    """Add an 81-element error-state correction to the 82-element state (eq. 58).

    Additive for r_o, r, v, parameters and environment states; multiplicative for the
    attitude, ``q+ = dq(dtheta) (x) q-`` with ``dtheta = dx[theta]`` (body axes).
    """
    out = x_nav_full.copy()
    for k in range(9):  # r_o, r, v
        out[k] += dx[k]
    dth = dx[9:12].copy()
    q = quat_normalize(quat_mul(dq_small(dth), x_nav_full[_F_Q:_F_Q + 4].copy()))
    for k in range(4):
        out[_F_Q + k] = q[k]
    for k in range(N_MARKOV):
        out[_F_P + k] += dx[N_DYN + k]
    return out


@njit(cache=True)
def ekf_update_inplace(x_nav_full, p, resid, h, r_cov, info):
    """Kalman update (eqs. 56-62) of ``x_nav_full`` (82,) and ``p`` (81, 81) in place.

    The same update as :func:`ekf_update`, exploiting the sparsity of ``h`` (m, 81) and
    the symmetry of ``p``: with ``W = H P`` and ``S = W H^T + R``
    (:func:`lunarnav.covariance.innovation_products`), ``K = W^T S^-1`` (Cholesky solve)
    and the Joseph form of :func:`lunarnav.covariance.joseph_apply`. Returns the
    normalized innovation squared ``resid^T S^-1 resid``. A non-finite residual or covariance diagonal, or an ``S``
    that is not positive definite, fills the state with NaN, leaves ``p`` and returns NaN.

    ``info`` (at least ``m + m * m``) receives the innovation ``resid`` and then the
    onboard innovation covariance ``S`` (row-major) once ``S`` is formed (the filter
    residual outputs, :data:`truth_sim.simulator.RESIDUAL_COLUMNS`); it is left as it was
    when the update stops before that.
    """
    n = p.shape[0]
    m = h.shape[0]
    ok = True
    for i in range(m):
        if not np.isfinite(resid[i]):
            ok = False
    for i in range(n):
        if not np.isfinite(p[i, i]):
            ok = False
    if not ok:
        x_nav_full[:] = np.nan
        return np.nan
    w, hw = innovation_products(p, h, r_cov)
    s = 0.5 * (hw + hw.T)
    for a in range(m):
        info[a] = resid[a]
        for b in range(m):
            info[m + m * a + b] = s[a, b]
    rhs = np.empty((m, n + 1))
    for a in range(m):
        for j in range(n):
            rhs[a, j] = w[a, j]
        rhs[a, n] = resid[a]
    sol = cholesky_solve_rows(s, rhs)  # [K^T | S^-1 resid]
    if not np.isfinite(sol[0, n]):
        x_nav_full[:] = np.nan
        return np.nan
    k = np.empty((n, m))
    dx = np.zeros(n)
    for i in range(n):
        for a in range(m):
            k[i, a] = sol[a, i]
    for i in range(n):
        for a in range(m):
            dx[i] += k[i, a] * resid[a]
    joseph_apply(p, k, w, hw)
    nis = 0.0
    for a in range(m):
        nis += resid[a] * sol[a, n]
    x_nav_full[:] = apply_correction(x_nav_full, dx)
    return nis


@njit(cache=True)
def ekf_update(x_nav_full, p, resid, h, r_cov):
    """Kalman update with residual ``resid = z - z_hat`` (eqs. 56-62).

    Parameters
    ----------
    x_nav_full : (82,) navigation state; p : (81, 81) covariance
    resid : (m,) measurement residual; h : (m, 81) sensitivity; r_cov : (m, m) noise covariance

    Returns
    -------
    x_new : (82,) corrected state; p_new : (81, 81) Joseph-form covariance;
    nis : float, normalized innovation squared ``resid^T S^-1 resid``

    A non-finite residual or covariance diagonal returns a NaN state (no exception
    inside the kernel; the caller reports the run as failed). The inputs are not
    modified (:func:`ekf_update_inplace` on copies).
    """
    x_new = x_nav_full.copy()
    p_new = p.copy()
    m = resid.shape[0]
    nis = ekf_update_inplace(x_new, p_new, resid, h, r_cov, np.empty(m * (1 + m)))
    return x_new, p_new, nis


@njit(cache=True)
def band_sigma(value, edges, sigma):
    """1-sigma of the band of ``edges`` (n+1,) holding ``value`` (edge bands extend outward)."""
    n = sigma.shape[0]
    for b in range(n - 1):
        if value < edges[b + 1]:
            return sigma[b]
    return sigma[n - 1]


@njit(cache=True)
def _diag(var):
    m = var.shape[0]
    r = np.zeros((m, m))
    for i in range(m):
        r[i, i] = var[i]
    return r


@njit(cache=True)
def starcam_update_inplace(x_nav_full, p, q_meas_i_sc, q_l_sc, var, info):
    """Star-camera update with the derived measurement (eqs. 59-60, B15), in place.

    ``q_meas_i_sc`` (4,) the camera output, ``q_l_sc`` (4,) the nominal mounting,
    ``var`` (3,) noise variances (rad^2). Returns the NIS; NaN (inputs unchanged) when
    the residual is undefined.
    """
    eps_hat = x_nav_full[_F_SC:_F_SC + 3].copy()
    z = starcam_derived(q_meas_i_sc, x_nav_full[_F_Q:_F_Q + 4].copy(), q_l_sc, eps_hat)
    if not np.all(np.isfinite(z)):
        return np.nan
    z_hat, h = starcam_prediction(x_nav_full, q_l_sc)
    return ekf_update_inplace(x_nav_full, p, z - z_hat, h, _diag(var), info)


@njit(cache=True)
def altimeter_update_inplace(x_nav_full, p, z, var, rho_moon, info):
    """Altimeter update (eqs. 32-33, B17) in place: ``z`` (1,) m, ``var`` (1,) m^2; NIS."""
    z_hat, h = altimeter_nav_rows(x_nav_full, 0.0, rho_moon)
    return ekf_update_inplace(x_nav_full, p, z - z_hat, h, _diag(var), info)


@njit(cache=True)
def velocimeter_update_inplace(x_nav_full, p, z, T_l_vel, var, omega_moon, info):
    """Velocimeter update (eqs. 34-35, B8) in place: ``z`` (3,) m/s in velocimeter axes."""
    z_hat, h = velocimeter_nav_rows(x_nav_full, T_l_vel, omega_moon)
    return ekf_update_inplace(x_nav_full, p, z - z_hat, h, _diag(var), info)


@njit(cache=True)
def trn_position_update_inplace(x_nav_full, p, z, dr_l_i, T_s_i, T_l_trn, var, info):
    """TRN position update (eqs. 39-40, B10) in place against the landmark ``dr_l_i``."""
    z_hat, h = trn_position_nav_rows(x_nav_full, dr_l_i, T_s_i, T_l_trn)
    return ekf_update_inplace(x_nav_full, p, z - z_hat, h, _diag(var), info)


@njit(cache=True)
def trn_angles_update_inplace(x_nav_full, p, z, dr_l_i, T_s_i, T_l_trn, var, info):
    """TRN angles update (eqs. 36-38, B12-B13) in place; NaN NIS, inputs unchanged, if
    the landmark is behind the sensor."""
    z_hat, h = trn_angles_nav_rows(x_nav_full, dr_l_i, T_s_i, T_l_trn)
    if not (np.all(np.isfinite(z_hat)) and np.all(np.isfinite(z))):
        return np.nan
    return ekf_update_inplace(x_nav_full, p, z - z_hat, h, _diag(var), info)


@njit(cache=True)
def starcam_update(x_nav_full, p, q_meas_i_sc, q_l_sc, var):
    """Star-camera update with the derived measurement (eqs. 59-60, B15).

    ``q_meas_i_sc`` (4,) the camera output, ``q_l_sc`` (4,) the nominal mounting,
    ``var`` (3,) noise variances (rad^2). Returns ``(x, P, nis)``; unchanged inputs and
    NaN NIS when the residual is undefined.
    """
    x, pp = x_nav_full.copy(), p.copy()
    nis = starcam_update_inplace(x, pp, q_meas_i_sc, q_l_sc, var, np.empty(_INFO))
    return x, pp, nis


@njit(cache=True)
def altimeter_update(x_nav_full, p, z, var, rho_moon):
    """Altimeter update (eqs. 32-33, B17): ``z`` (1,) m, ``var`` (1,) m^2."""
    x, pp = x_nav_full.copy(), p.copy()
    nis = altimeter_update_inplace(x, pp, z, var, rho_moon, np.empty(_INFO))
    return x, pp, nis


@njit(cache=True)
def velocimeter_update(x_nav_full, p, z, T_l_vel, var, omega_moon):
    """Velocimeter update (eqs. 34-35, B8): ``z`` (3,) m/s in velocimeter axes."""
    x, pp = x_nav_full.copy(), p.copy()
    nis = velocimeter_update_inplace(x, pp, z, T_l_vel, var, omega_moon, np.empty(_INFO))
    return x, pp, nis


@njit(cache=True)
def trn_position_update(x_nav_full, p, z, dr_l_i, T_s_i, T_l_trn, var):
    """TRN position update (eqs. 39-40, B10) against the landmark ``dr_l_i`` (m, inertial)."""
    x, pp = x_nav_full.copy(), p.copy()
    nis = trn_position_update_inplace(x, pp, z, dr_l_i, T_s_i, T_l_trn, var, np.empty(_INFO))
    return x, pp, nis


@njit(cache=True)
def trn_angles_update(x_nav_full, p, z, dr_l_i, T_s_i, T_l_trn, var):
    """TRN angles update (eqs. 36-38, B12-B13); skipped (NaN NIS) if the landmark is behind."""
    x, pp = x_nav_full.copy(), p.copy()
    nis = trn_angles_update_inplace(x, pp, z, dr_l_i, T_s_i, T_l_trn, var, np.empty(_INFO))
    return x, pp, nis


# ---------------------------------------------------------------- Python helpers
def covariance_ticks(schedule, n_ticks=None, coast_ticks=20, burn_ticks=10):
    """Ticks that end a covariance-propagation segment, sorted, int64.

    Every measurement tick, output tick, accelerometer-mode change, map-tier and
    terrain-tier tick and the last tick ``n_ticks`` (default: the schedule's) end a
    segment; in between, segments are at most ``coast_ticks`` IMU steps long, and at
    most ``burn_ticks`` while the accelerometer is in use (the attitude and the thrust
    turn fastest in powered flight). LinCov may use the same epochs.
    """
    n = schedule.n_ticks if n_ticks is None else int(n_ticks)
    if coast_ticks < 1 or burn_ticks < 1:
        raise ValueError("coast_ticks and burn_ticks must be >= 1")
    forced = np.zeros(n + 1, dtype=bool)
    mt = schedule.meas_tick[schedule.meas_tick <= n]
    forced[mt] = True
    ot = schedule.output_ticks[schedule.output_ticks <= n]
    forced[ot] = True
    acc = np.asarray(schedule.accel_on[:n], dtype=bool)
    change = np.nonzero(acc[1:] != acc[:-1])[0] + 1
    forced[change] = True
    for k in (schedule.map_near_tick, schedule.terrain_near_tick):
        if 0 < k <= n:
            forced[k] = True
    forced[n] = True
    forced[0] = False
    out = []
    last = 0
    for k in range(1, n + 1):
        limit = burn_ticks if acc[k - 1] else coast_ticks
        if forced[k] or k - last >= limit:
            out.append(k)
            last = k
    return np.array(out, dtype=np.int64)


def initial_estimate(nominal, tick=0):
    """Initial navigation state (82,): the nominal at ``tick`` with zero parameter and
    environment estimates (the filter starts on the reference)."""
    x = np.zeros(NAV_FULL["eps_grav"].stop)
    x[NAV_FULL["r_o"]] = nominal.r_site_i[tick]
    x[NAV_FULL["r"]] = nominal.r_i[tick]
    x[NAV_FULL["v"]] = nominal.v_i[tick]
    x[NAV_FULL["q"]] = nominal.q_i_l[tick]
    return x


def initial_covariance(scenario, nominal, which="filter"):
    """Initial 81 x 81 error covariance (NAV layout) of ``which`` models at deorbit.

    :func:`lunarnav.model_arrays.initial_nav_covariance`: landing site, position and
    velocity rotated to inertial, attitude (body axes), parameters and environment at
    their steady-state variances (far tiers).
    """
    return initial_nav_covariance(scenario, nominal, which)


__all__ = ["N_DYN", "N_MARKOV", "nav_covariance_blocks", "propagate_covariance",
           "apply_correction", "ekf_update", "ekf_update_inplace", "starcam_update_inplace",
           "altimeter_update_inplace", "velocimeter_update_inplace",
           "trn_position_update_inplace", "trn_angles_update_inplace", "band_sigma",
           "starcam_update", "altimeter_update", "velocimeter_update", "trn_position_update", "trn_angles_update", "covariance_ticks",
           "initial_estimate", "initial_covariance"]
