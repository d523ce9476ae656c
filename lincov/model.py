"""The linearized closed loop of truth and flight software along the nominal.

LinCov (Geller 2006 framework; docs/model_reference.md, "The LinCov engine") propagates the covariance of
the augmented state ``[dx (84 truth dispersions); dx_hat (81 navigation dispersions)]``.
Every matrix here is assembled from the analytic partials that sit beside the models
the Monte Carlo runs (``truth_sim``, ``flight_sw``, ``lunarnav.models``), evaluated on
the nominal, where all error parameters are zero and navigation equals truth.

The augmented state is kept in *structured* order so that the Markov rows of the
transition matrix are diagonal (:mod:`lunarnav.covariance`)::

    [truth r_o r v theta omega (15) | nav r_o r v theta (12)
     | truth params + env (69)       | nav params + env (69)]

Closed loop (all deviations from the nominal; body axes ``l``, inertial ``i``):

* truth translational: ``dv' = G dr + d a_thrust + d eps_grav + w_a`` with
  ``d a_thrust`` from eq. 20 driven by the body command of eq. 63, which depends on the
  navigation dispersions ``(dr_hat, dv_hat, dtheta_hat)``;
* truth rotational: ``domega' = d/domega(Euler) domega + I^-1 d T_torque + w_alpha`` with
  the torque of eqs. 21, 64-65 driven by ``dtheta_hat`` and the compensated gyro output,
  which depends on the truth rate and gyro errors;
* navigation: ``dx_hat_kin' = F_hat dx_hat + N d y~`` where ``d y~`` is the IMU output
  dispersion (eqs. 26-27), itself a function of the truth dispersions and IMU noise.

The onboard covariance ``P_hat`` (81, navigation layout, already ``[12 | 69]``) is
propagated with the filter's own copy of the models (``which="filter"``).
"""

import dataclasses
from collections import namedtuple
from dataclasses import dataclass

import numpy as np
from numba import njit

from flight_sw.control import attitude_command_partials, translational_command_partials
from flight_sw.navigation import (compensate_gyro_partials, imu_noise_density, nav_input_jacobian,
                                  nav_jacobian)
from flight_sw.schedule import ALTIMETER, MAX_ROWS, SENSORS, STARCAM, VELOCIMETER
from lunarnav import sensors
from lunarnav.constants import GM_MOON, J2_MOON, OMEGA_MOON, R_J2_MOON, RHO_MOON
from lunarnav.frames import lvlh_dcm, relative_speed, site_dcm
from lunarnav.linalg import add_block, mm, set_block
from lunarnav.model_arrays import initial_truth_covariance, scenario_arrays
from lunarnav.models import measurements as meas
from lunarnav.models.gravity import gravity_gradient
from lunarnav.models.markov import distance_rate
from lunarnav.rotations import quat_to_dcm, skew
from lunarnav.states import (NAV, NAV_IN_TRUTH, N_PARAM, N_TRUTH_FULL, TRUTH, TRUTH_FULL,
                             nav_full_of_truth)
from truth_sim.actuators import thrust_accel_partials, torque_partials
from truth_sim.dynamics import rotational_accel_partials
from truth_sim.imu import accel_output_partials, gyro_output_partials

# ---------------------------------------------------------------- structured layout
ND_T, ND_N = 15, 12                 # dynamic states: truth, navigation
NP_T, NP_N = 69, 69                 # Markov states: truth, navigation
ND = ND_T + ND_N                    # 27
_NAV_V0 = NAV["v"].start            # velocity rows of the onboard kinematic block
N_AUG = ND + NP_T + NP_N            # 165
_N_TRUTH, _N_NAV = TRUTH.size, NAV.size     # 84, 81 (error states)
_T_RO, _T_R, _T_V, _T_TH, _T_W = 0, 3, 6, 9, 12
_N_RO, _N_R, _N_V, _N_TH = 15, 18, 21, 24

#: structured index -> natural augmented index (truth 0..83, navigation 84..164)
PERM = np.concatenate([np.arange(0, ND_T), TRUTH.size + np.arange(0, ND_N),
                       np.arange(ND_T, TRUTH.size), TRUTH.size + np.arange(ND_N, NAV.size)])
#: structured indices of the truth states, in TRUTH order (84,)
TRUTH_IN_STRUCT = np.concatenate([np.arange(0, ND_T), ND + np.arange(NP_T)])
#: structured indices of the navigation states, in NAV order (81,)
NAV_IN_STRUCT = np.concatenate([ND_T + np.arange(ND_N), ND + NP_T + np.arange(NP_N)])


_EYE3 = np.eye(3)
_Z33 = np.zeros((3, 3))


def _tp(block):
    """Column (within the Markov block of F_dp) of a truth parameter/env block."""
    s = TRUTH[block]
    return slice(s.start - ND_T, s.stop - ND_T)


def _np(block):
    """Column (within the Markov block of F_dp) of a navigation parameter/env block."""
    s = NAV[block]
    return slice(NP_T + s.start - ND_N, NP_T + s.stop - ND_N)


#: Noise inputs of the dense block: name -> column slice of the (27 x 18) input matrix.
NOISE_INPUTS = {
    "nongrav": slice(0, 3), "angular": slice(3, 6), "thrust": slice(6, 9),
    "torque": slice(9, 12), "accel": slice(12, 15), "gyro": slice(15, 18),
}


@dataclass(frozen=True)
class Step:
    """Continuous model of one propagation interval (structured order)."""

    f_dd: np.ndarray      # (27, 27)
    f_dp: np.ndarray      # (27, 138)
    lam: np.ndarray       # (138,) Markov rates
    b_w: np.ndarray       # (27, 18) noise input matrix (columns NOISE_INPUTS)
    s_w: np.ndarray       # (18,) noise spectral densities (truth)
    var_p: np.ndarray     # (138,) steady-state variances of the Markov states (truth; nav 0)
    # onboard model (navigation layout)
    fh_dd: np.ndarray     # (12, 12)
    fh_dp: np.ndarray     # (12, 69)
    lam_h: np.ndarray     # (69,)
    sh_dd: np.ndarray     # (12, 12)
    var_h: np.ndarray     # (69,)


@dataclass(frozen=True)
class Measurement:
    """One measurement event linearized on the nominal."""

    sensor: int
    h_aug: np.ndarray     # (m, 165) structured: [H_truth, -H_hat] placed in their columns
    h_truth: np.ndarray   # (m, 84)
    h_nav: np.ndarray     # (m, 81)
    r_truth: np.ndarray   # (m, m) true measurement-noise covariance
    r_filter: np.ndarray  # (m, m) the filter's value


@dataclass(frozen=True)
class Reset:
    """A state drawn afresh at one tick (map tier switch, near-site terrain)."""

    owner: str                  # budget reset tag ("map", "terrain")
    truth_struct: np.ndarray    # structured indices of the truth state
    nav_struct: np.ndarray      # structured indices of its navigation dispersion
    nav_index: np.ndarray       # its indices in the navigation (onboard) layout
    var_truth: float            # new truth variance
    var_filter: float           # the filter's new variance


def _selectors():
    """Selectors of (position, velocity, attitude, site-relative position) blocks.

    Navigation error ``e = dx_hat - M dx``: +1 on the navigation state, -1 on the truth
    state; relative error ``(r_hat - r_o_hat) - (r - r_o)``.
    """
    rows = [3 * k + np.arange(3) for k in range(4)]
    err = np.zeros((12, N_AUG))
    disp = np.zeros((12, N_AUG))
    onb = np.zeros((12, NAV.size))
    for k, blk in enumerate(("r", "v", "theta")):
        err[rows[k], NAV_IN_STRUCT[NAV.index(blk)]] = 1.0
        err[rows[k], TRUTH_IN_STRUCT[TRUTH.index(blk)]] = -1.0
        disp[rows[k], TRUTH_IN_STRUCT[TRUTH.index(blk)]] = 1.0
        onb[rows[k], NAV.index(blk)] = 1.0
    err[rows[3], NAV_IN_STRUCT[NAV.index("r")]] = 1.0
    err[rows[3], NAV_IN_STRUCT[NAV.index("r_o")]] = -1.0
    err[rows[3], TRUTH_IN_STRUCT[TRUTH.index("r")]] = -1.0
    err[rows[3], TRUTH_IN_STRUCT[TRUTH.index("r_o")]] = 1.0
    disp[rows[3], TRUTH_IN_STRUCT[TRUTH.index("r")]] = 1.0
    disp[rows[3], TRUTH_IN_STRUCT[TRUTH.index("r_o")]] = -1.0
    onb[rows[3], NAV.index("r")] = 1.0
    onb[rows[3], NAV.index("r_o")] = -1.0
    m_err = np.zeros((NAV.size, N_AUG))
    m_err[np.arange(NAV.size), NAV_IN_STRUCT] = 1.0
    m_err[np.arange(NAV.size), TRUTH_IN_STRUCT[NAV_IN_TRUTH]] = -1.0
    return err, disp, onb, m_err


def truth_full_on(st):
    """The truth's full state (85, or stacked (n, 85)) on the nominal state ``st``
    (:meth:`trajectory.nominal.NominalTrajectory.state_at`): site, position, velocity,
    attitude and body rate, every error state zero."""
    x = np.zeros(np.shape(st.r_i)[:-1] + (N_TRUTH_FULL,))
    x[..., TRUTH_FULL["r_o"]] = st.r_site_i
    x[..., TRUTH_FULL["r"]] = st.r_i
    x[..., TRUTH_FULL["v"]] = st.v_i
    x[..., TRUTH_FULL["q"]] = st.q_i_l
    x[..., TRUTH_FULL["omega"]] = st.omega_l
    return x


def nav_full_on(st):
    """The navigation full state (82, or stacked) on the nominal state ``st``."""
    return nav_full_of_truth(truth_full_on(st))


class LinearModel:
    """Partials of the closed loop along one nominal, for one scenario.

    Parameters
    ----------
    scenario : lunarnav.scenario.Scenario
    nominal : trajectory.nominal.NominalTrajectory
    schedule : flight_sw.schedule.Schedule
    """

    nd = ND
    nd_nav = ND_N
    n_aug = N_AUG
    truth_in_struct = TRUTH_IN_STRUCT
    nav_in_struct = NAV_IN_STRUCT
    nav_in_truth = NAV_IN_TRUTH
    sel_err, sel_disp, sel_onb, m_err = _selectors()

    def __init__(self, scenario, nominal, schedule):
        self.scenario = scenario
        self.nominal = nominal
        self.schedule = schedule
        #: the scenario's model arrays (:mod:`lunarnav.model_arrays`), both sides
        self.arrays = arr = scenario_arrays(scenario)
        self._torque = None
        self.terrain_k = TRUTH["alt_terrain"].start - TRUTH["params"].start
        self._z3 = np.zeros(3)
        self.s_w = np.concatenate([np.full(3, arr.truth.psd[k]) for k in NOISE_INPUTS])
        # constant parts of the Markov rates: the parameters' -1/tau, the
        # terrain and environment rates follow the speed
        self._base_rates = {w: np.concatenate([-arr.side(w).rate, np.zeros(NP_T - N_PARAM)])
                            for w in ("truth", "filter")}
        # steady-state variances per tier: the terrain and map states switch to their
        # near-site tier at the schedule's ticks (the Markov driving noise follows the tier)
        self._tiers = []
        k_map = TRUTH["eps_map"].start - TRUTH["params"].start
        if schedule.terrain_near_tick > 0:
            self._tiers.append((schedule.terrain_near_tick * schedule.step, [self.terrain_k],
                                "terrain_near"))
        if schedule.map_near_tick > 0:
            self._tiers.append((schedule.map_near_tick * schedule.step,
                                [k_map, k_map + 1, k_map + 2], "map_near"))
        self._var_cache = {}
        #: ticks of the tier switches: propagation steps must not straddle them
        self.tier_ticks = tuple(int(round(ts / schedule.step)) for ts, _, _ in self._tiers)
        #: the constant inputs of every step, a plain tuple in :data:`StepModel` order
        #: (numba's fast argument path; a namedtuple argument costs a few us per call)
        self.step_model = tuple(StepModel(
            K_r=arr.K_r, K_v=arr.K_v, K_theta=arr.K_theta, K_omega=arr.K_omega,
            inertia=arr.inertia, omega_skew=skew(np.array([0.0, 0.0, OMEGA_MOON])),
            inv_d_h=arr.filter.env_rate, s_accel=np.full(3, arr.filter.psd["accel"]),
            s_gyro=np.full(3, arr.filter.psd["gyro"]), s_nongrav=float(arr.filter.psd["nongrav"]),
            cols=_COLS))
        self._r_meas = {}
        self.resets = {}
        if schedule.map_near_tick > 0:
            blk = "eps_map"
            self.resets.setdefault(schedule.map_near_tick, []).append(Reset(
                "map", TRUTH_IN_STRUCT[TRUTH.index(blk)], NAV_IN_STRUCT[NAV.index(blk)],
                NAV.index(blk), arr.truth.map_near ** 2, arr.filter.map_near ** 2))
        # The near-site terrain tier needs no reset: the terrain error is correlated over
        # 10 m of travel (nearly white), and its Markov driving noise follows the tier from
        # the switch on (tier_variances), as the simulator draws it.

    def lvlh_at(self, t):
        """LVLH DCM ``T_i^lvlh`` of the nominal at ``t`` (s)."""
        k = getattr(self, "_row_of", {}).get(float(t))
        if k is not None:
            return lvlh_dcm(self._rows.r_i[k], self._rows.v_i[k])
        st = self.nominal_at(t)
        return lvlh_dcm(st.r_i, st.v_i)

    # ------------------------------------------------------------ nominal states
    def precompute(self, times):
        """Interpolate the nominal once at every time the run will ask for (vectorized);
        :meth:`nominal_at` and :meth:`nominal_rows` then take their rows."""
        self._times = np.unique(np.asarray(times, dtype=float))
        self._rows = self.nominal.state_at(self._times)
        self._row_of = dict(zip(self._times.tolist(), range(self._times.size)))
        self._fields = tuple(f.name for f in dataclasses.fields(self._rows))

    def nominal_rows(self, times):
        """The nominal at many times (s): a state whose fields have a leading axis of
        ``times``; the precomputed rows where there are some, the others interpolated."""
        times = np.asarray(times, dtype=float)
        cached = getattr(self, "_times", None)
        if cached is None or not cached.size or not times.size:
            return self.nominal.state_at(times)
        k = np.minimum(np.searchsorted(cached, times), cached.size - 1)
        hit = cached[k] == times
        st = self._rows
        fields = self._fields
        out = {f: getattr(st, f)[k] for f in fields}
        if not hit.all():
            miss = self.nominal.state_at(times[~hit])
            for f in fields:
                out[f][~hit] = getattr(miss, f)
        return type(st)(**out)

    def nominal_at(self, t):
        """The nominal at ``t`` (s): the precomputed row when there is one."""
        k = getattr(self, "_row_of", {}).get(float(t))
        if k is None:
            return self.nominal.state_at(float(t))
        st = self._rows
        return type(st)(**{f: getattr(st, f)[k] for f in self._fields})


    def tier_variances(self, which, t):
        """Steady-state variances (69,) of the Markov states at ``t`` (s), tier switches applied."""
        active = tuple(k for k, (ts, _, _) in enumerate(self._tiers) if t >= ts - 1e-9)
        key = (which, active)
        var = self._var_cache.get(key)
        if var is None:
            side = self.arrays.side(which)
            var = side.var.copy()
            for k in active:
                _, idx, tier = self._tiers[k]
                var[idx] = getattr(side, tier) ** 2
            self._var_cache[key] = var
        return var

    # ------------------------------------------------------------ dynamics
    def step(self, t0, t1, accel_on, thrusting):
        """Continuous closed-loop model of the interval [t0, t1] (s), linearized at its midpoint
        (:meth:`steps` of one interval)."""
        s = self.steps([t0], [t1], [bool(accel_on)], [bool(thrusting)])
        return Step(**{f: getattr(s, f) if f == "s_w" else getattr(s, f)[0]
                       for f in Step.__dataclass_fields__})

    def steps(self, t0, t1, accel_on, thrusting):
        """:meth:`step` of many intervals ``[t0[k], t1[k]]`` (s) at once, stacked.

        The same partials (:func:`_assemble_step`, called once per interval from one
        compiled loop) and the same nominal inputs as :meth:`step`, computed for all
        intervals in one pass; returns a :class:`Step` whose fields have a leading axis
        of intervals (``s_w`` stays (18,)).
        """
        t0 = np.asarray(t0, dtype=float)
        t1 = np.asarray(t1, dtype=float)
        thrusting = np.asarray(thrusting, dtype=np.bool_)
        accel_on = np.asarray(accel_on, dtype=np.bool_)
        n = t0.size
        sts = self.nominal_rows(0.5 * (t0 + t1))
        q = np.asarray(sts.q_i_l, dtype=float).reshape(n, 4)
        r = np.asarray(sts.r_i, dtype=float).reshape(n, 3)
        v = np.asarray(sts.v_i, dtype=float).reshape(n, 3)
        w = np.asarray(sts.omega_l, dtype=float).reshape(n, 3)
        xn = nav_full_on(sts)
        # mean nominal thrust (thrusting only) and torque over each interval: the record's
        # rows of the interval (tests/test_lincov_compiled.py sums them one interval at a time)
        if self._torque is None:
            self._torque = self.nominal.torque_feedforward(self.arrays.inertia)
        nom = self.nominal
        k0 = np.searchsorted(nom.t, t0 + 1e-9, side="right") - 1
        k1 = np.maximum(k0 + 1, np.searchsorted(nom.t, t1 - 1e-9, side="right"))
        a_i = _row_means(np.ascontiguousarray(nom.a_thrust_i, dtype=float), k0, k1)
        a_i[~thrusting] = 0.0
        t_nom = _row_means(np.ascontiguousarray(self._torque, dtype=float), k0, k1)
        lam_t = self._markov_rates_batch("truth", r, v)
        lam_h = self._markov_rates_batch("filter", r, v)
        f, fp, b, d_d, fh_dp, sh = _assemble_steps(
            q, r, v, w, a_i, t_nom, xn, thrusting, accel_on,
            np.ascontiguousarray(-lam_h[:, :N_PARAM]), self.step_model)
        var_t = np.empty((n, NP_T))
        var_h = np.empty((n, NP_N))
        # few distinct sets of active tiers: one tier_variances per set
        ts = np.array([x[0] for x in self._tiers], dtype=float).reshape(-1)
        _, first, which = np.unique(t0[:, None] >= ts[None, :] - 1e-9, axis=0,
                                       return_index=True, return_inverse=True)
        which = which.reshape(-1)
        for u, k in enumerate(first):
            var_t[which == u] = self.tier_variances("truth", t0[k])
            var_h[which == u] = self.tier_variances("filter", t0[k])
        var_p = np.concatenate([var_t, np.zeros((n, NP_N))], axis=1)
        return Step(f_dd=f, f_dp=fp, lam=np.concatenate([lam_t, lam_h], axis=1), b_w=b,
                    s_w=self.s_w, var_p=var_p, fh_dd=d_d, fh_dp=fh_dp, lam_h=lam_h, sh_dd=sh,
                    var_h=var_h)

    def _markov_rates_batch(self, which, r, v):
        """The rates ``lam`` (n, 69) of the parameter + environment states at many nominal
        states: the constant ``-1/tau``, the terrain's distance rate at the surface-relative
        speed and the environment's ``-|v|/d``."""
        side = self.arrays.side(which)
        inv_d = side.env_rate
        lam = np.repeat(self._base_rates[which][None, :], r.shape[0], axis=0)
        lam[:, self.terrain_k] = -_distance_rates(side.terrain_d, r, v)
        vn = np.sqrt(v[:, 0] * v[:, 0] + v[:, 1] * v[:, 1] + v[:, 2] * v[:, 2])
        lam[:, lam.shape[1] - inv_d.size:] = -vn[:, None] * inv_d[None, :]
        return lam

    # ------------------------------------------------------------ measurements
    def measurement(self, tick, sensor):
        """Linearized measurement ``sensor`` (code of flight_sw.schedule) at ``tick``."""
        t = tick * self.schedule.step
        st = self.nominal_at(t)
        xt = truth_full_on(st)
        xn = nav_full_on(st)
        sc = self.scenario
        if sensor in _BATCHED:
            m, ht, hn = self._sensor_rows(np.array([sensor], dtype=np.int64), xt[None], xn[None])
            ht, hn = ht[0, :m[0]].copy(), hn[0, :m[0]].copy()
        elif 0 <= sensor < len(SENSORS):  # any declared sensor: its rows and their arguments
            decl = sensors.SENSORS[sensor]
            f_truth, f_nav = decl.rows_functions()
            t_s_i = site_dcm(t, sc.trajectory.site_latitude, sc.trajectory.site_longitude,
                             OMEGA_MOON).T.copy()
            ctx = [meas.RowsContext(self.arrays.side(w), self.arrays.truth, t, st.r_i, st.r_site_i,
                                    st.q_i_l, t_s_i) for w in ("truth", "filter")]
            _, ht = f_truth(xt, *decl.rows_args(ctx[0]))
            _, hn = f_nav(xn, *decl.rows_args(ctx[1]))
        else:
            raise ValueError(f"unknown sensor code {sensor}")
        if sensor == ALTIMETER:
            r_t, r_f = self._altimeter_noise(st.r_i)
        else:
            r_t, r_f = self._meas_noise(sensor)
        m = ht.shape[0]
        h_aug = np.zeros((m, N_AUG))
        h_aug[:, TRUTH_IN_STRUCT] = ht
        h_aug[:, NAV_IN_STRUCT] = -hn
        return Measurement(sensor=sensor, h_aug=h_aug, h_truth=ht, h_nav=hn, r_truth=r_t,
                           r_filter=r_f)

    def measurement_stack(self, ticks, sensors):
        """:meth:`measurement` of many events, stacked and zero-padded to ``MAX_ROWS``
        (:data:`flight_sw.schedule.MAX_ROWS`, 3) rows.

        Returns ``rows`` (ne,) int, ``h_aug`` (ne, MAX_ROWS, 165), ``h_nav`` (ne, MAX_ROWS,
        81), ``r_truth`` and ``r_filter`` (ne, MAX_ROWS, MAX_ROWS). The star-camera, altimeter and velocimeter
        events (nearly all of them) take their rows from one compiled loop over the same
        model functions (:func:`_rows_stack`); the TRN events one :meth:`measurement` each.
        """
        ticks = np.asarray(ticks, dtype=np.int64)
        sensors = np.asarray(sensors, dtype=np.int64)
        ne = ticks.size
        rows = np.zeros(ne, dtype=np.int64)
        h_aug = np.zeros((ne, MAX_ROWS, N_AUG))
        h_nav = np.zeros((ne, MAX_ROWS, NAV.size))
        r_t = np.zeros((ne, MAX_ROWS, MAX_ROWS))
        r_f = np.zeros((ne, MAX_ROWS, MAX_ROWS))
        batch = np.flatnonzero(np.isin(sensors, _BATCHED))
        if batch.size:
            sts = self.nominal_rows(ticks[batch] * self.schedule.step)
            code = sensors[batch]
            m, ht, hn = self._sensor_rows(code, truth_full_on(sts), nav_full_on(sts))
            rows[batch] = m
            h_aug[batch[:, None], :, TRUTH_IN_STRUCT[None, :]] = np.transpose(ht, (0, 2, 1))
            h_aug[batch[:, None], :, NAV_IN_STRUCT[None, :]] = -np.transpose(hn, (0, 2, 1))
            h_nav[batch] = hn
            for s in (STARCAM, VELOCIMETER):
                r_t[batch[code == s]], r_f[batch[code == s]] = self._meas_noise(s)
            for e, r in zip(batch[code == ALTIMETER], sts.r_i[code == ALTIMETER]):
                r_t[e, :1, :1], r_f[e, :1, :1] = self._altimeter_noise(r)
        for e in np.flatnonzero(~np.isin(sensors, _BATCHED)):
            m = self.measurement(int(ticks[e]), int(sensors[e]))
            k = rows[e] = m.h_aug.shape[0]
            h_aug[e, :k] = m.h_aug
            h_nav[e, :k] = m.h_nav
            r_t[e, :k, :k] = m.r_truth
            r_f[e, :k, :k] = m.r_filter
        return rows, h_aug, h_nav, r_t, r_f

    def _sensor_rows(self, code, xt, xn):
        """:func:`_rows_stack` of the events ``code`` at the stacked full states."""
        tr, fl = self.arrays.truth, self.arrays.filter
        return _rows_stack(code, xt, xn, tr.q_l_sc, fl.q_l_sc, tr.mounts["velocimeter"],
                           fl.mounts["velocimeter"])

    def _altimeter_noise(self, r_i):
        """(R_truth, R_filter) (1, 1) of the altimeter at the position ``r_i`` (m): its noise
        depends on the altitude."""
        alt = float(np.linalg.norm(r_i) - RHO_MOON)
        return tuple(np.diag(self.scenario.measurement_noise("altimeter", w, altitude=alt) ** 2)
                     for w in ("truth", "filter"))

    def _meas_noise(self, sensor):
        """(R_truth, R_filter) of a sensor whose noise does not depend on the state."""
        hit = self._r_meas.get(sensor)
        if hit is None:
            name = SENSORS[sensor]
            hit = self._r_meas[sensor] = tuple(
                np.diag(self.arrays.side(w).meas_sigma[name] ** 2) for w in ("truth", "filter"))
        return hit

    # ------------------------------------------------------------ initial covariance
    def initial_truth_covariance(self, which="truth"):
        """84 x 84 covariance of the truth dispersions at deorbit (navigation starts on the nominal).

        :func:`lunarnav.model_arrays.initial_truth_covariance` of ``which`` models,
        symmetrized.
        """
        p = initial_truth_covariance(self.scenario, self.nominal, which)
        return 0.5 * (p + p.T)


#: Column offsets (within F_dp) used by :func:`_assemble_step`, in this order.
_COL_BLOCKS = (("t", "eps_grav"), ("t", "thrust_f"), ("t", "thrust_eps"), ("t", "thrust_b"),
               ("t", "gyro_f"), ("t", "gyro_eps"), ("t", "gyro_b"), ("n", "gyro_f"),
               ("n", "gyro_eps"), ("n", "gyro_b"), ("t", "torque_f"), ("t", "torque_eps"),
               ("t", "torque_b"), ("t", "accel_f"), ("t", "accel_eps"), ("t", "accel_b"))
_COLS = np.array([(_tp(b) if w == "t" else _np(b)).start for w, b in _COL_BLOCKS], dtype=np.int64)
_NI = np.array([NOISE_INPUTS[k].start for k in
                ("nongrav", "angular", "thrust", "torque", "accel", "gyro")], dtype=np.int64)
#: Constant inputs of :func:`_assemble_step`, one per model: gains ``K_r``, ``K_v``,
#: ``K_theta``, ``K_omega`` (3, 3), inertia (3, 3) kg m^2, ``omega_skew`` the Moon's
#: rotation ``[omega x]`` (3, 3, 1/s), the filter's environment rates ``inv_d_h`` (6,
#: 1/m), IMU noise densities ``s_accel``, ``s_gyro`` (3,) and ``s_nongrav`` (float),
#: the F_dp column offsets ``cols`` (:data:`_COLS`).
StepModel = namedtuple("StepModel", "K_r K_v K_theta K_omega inertia omega_skew inv_d_h "
                                    "s_accel s_gyro s_nongrav cols")


@njit(cache=True)
def _add3(dst, r0, c0, m):
    for i in range(3):
        for j in range(3):
            dst[r0 + i, c0 + j] += m[i, j]


@njit(cache=True)
def _assemble_step(q, r, v, w, a_i, t_nom, xn, thrusting, accel_on, inv_tau_h, model):
    """Closed-loop partials of one interval (see :meth:`LinearModel.step`), structured order.

    Parameters
    ----------
    q (4,), r (3,), v (3,), w (3,) : nominal attitude ``q_i_l``, inertial position (m) and
        velocity (m/s), body rate (rad/s) at the interval's midpoint
    a_i : (3,) mean nominal thrust acceleration (m/s^2, inertial; 0 in coast)
    t_nom : (3,) mean nominal torque feed-forward (N m, body)
    xn : (82,) the navigation state on the nominal
    thrusting, accel_on : engine on, accelerometer used
    inv_tau_h : (63,) the filter's parameter rates (1/s), the terrain's at this speed
    model : tuple, the constant inputs in :data:`StepModel` order

    Returns f_dd (27, 27), f_dp (27, 138), b_w (27, 18), the onboard F_dd (12, 12),
    F_dp (12, 69) and kinematic noise density (12, 12).
    """
    K_r, K_v, K_theta, K_omega, inertia, omega_skew, inv_d_h, s_accel, s_gyro, s_nongrav, cols = \
        model
    z3 = np.zeros(3)
    eye = np.eye(3)
    t_i_l = quat_to_dcm(q)
    a_l = t_i_l @ a_i
    ni_ng, ni_ang, ni_thr, ni_tor, ni_acc, ni_gyr = _NI[0], _NI[1], _NI[2], _NI[3], _NI[4], _NI[5]
    c_grav, c_tf, c_te, c_tb = cols[0], cols[1], cols[2], cols[3]
    c_gf, c_ge, c_gb, c_ngf, c_nge, c_ngb = cols[4], cols[5], cols[6], cols[7], cols[8], cols[9]
    c_qf, c_qe, c_qb, c_af, c_ae, c_ab = cols[10], cols[11], cols[12], cols[13], cols[14], cols[15]
    f = np.zeros((ND, ND))
    fp = np.zeros((ND, NP_T + NP_N))
    b = np.zeros((ND, 18))
    # ---- truth translational
    set_block(f, _T_RO, _T_RO, omega_skew)
    set_block(f, _T_R, _T_V, eye)
    set_block(f, _T_V, _T_R, gravity_gradient(r, GM_MOON, J2_MOON, R_J2_MOON))
    set_block(fp, _T_V, c_grav, eye)
    set_block(b, _T_V, ni_ng, eye)
    z33 = np.zeros((3, 3))
    d_th, d_acom, d_f, d_eps, d_b = z33, z33, z33, z33, z33
    c_r, c_v, c_th = z33, z33, z33
    if thrusting:
        d_th, d_acom, d_f, d_eps, d_b = thrust_accel_partials(q, a_l, z3, z3, z3, z3)
        c_r, c_v, c_th = translational_command_partials(r, v, a_i, r, v, q, K_r, K_v, True)
        _add3(f, _T_V, _T_TH, d_th)
        _add3(f, _T_V, _N_R, mm(d_acom, c_r))
        _add3(f, _T_V, _N_V, mm(d_acom, c_v))
        _add3(f, _T_V, _N_TH, mm(d_acom, c_th))
        _add3(fp, _T_V, c_tf, d_f)
        _add3(fp, _T_V, c_te, d_eps)
        _add3(fp, _T_V, c_tb, d_b)
        set_block(b, _T_V, ni_thr, d_b)
    # ---- truth rotational
    set_block(f, _T_TH, _T_TH, -skew(w))
    set_block(f, _T_TH, _T_W, eye)
    w_w, w_t, w_alpha = rotational_accel_partials(w, z3, inertia, z3)
    _add3(f, _T_W, _T_W, w_w)
    set_block(b, _T_W, ni_ang, w_alpha)
    q_tc, q_tf, q_te, q_tb = torque_partials(t_nom, z3, z3, z3, z3)
    m_t = mm(w_t, q_tc)
    k_th, k_om = attitude_command_partials(q, w, q, w, K_theta, K_omega)
    y_w, y_f, y_e, y_b = gyro_output_partials(w, z3, z3, z3, z3)
    g_m, g_f, g_e, g_b = compensate_gyro_partials(w, z3, z3, z3)
    mk = mm(m_t, k_om)
    mkg = mm(mk, g_m)
    _add3(f, _T_W, _N_TH, mm(m_t, k_th))
    _add3(f, _T_W, _T_W, mm(mkg, y_w))
    _add3(fp, _T_W, c_gf, mm(mkg, y_f))
    _add3(fp, _T_W, c_ge, mm(mkg, y_e))
    _add3(fp, _T_W, c_gb, mm(mkg, y_b))
    _add3(fp, _T_W, c_ngf, mm(mk, g_f))
    _add3(fp, _T_W, c_nge, mm(mk, g_e))
    _add3(fp, _T_W, c_ngb, mm(mk, g_b))
    _add3(fp, _T_W, c_qf, mm(w_t, q_tf))
    _add3(fp, _T_W, c_qe, mm(w_t, q_te))
    _add3(fp, _T_W, c_qb, mm(w_t, q_tb))
    set_block(b, _T_W, ni_tor, mm(w_t, q_tb))
    set_block(b, _T_W, ni_gyr, mm(mkg, y_b))
    # ---- navigation (the filter's own models)
    d_d, d_p, d_e, _, _, _ = nav_jacobian(xn, a_l, w, inv_tau_h, inv_d_h, GM_MOON, J2_MOON,
                                          R_J2_MOON, OMEGA_MOON, accel_on)
    n_in = nav_input_jacobian(xn, a_l, w, accel_on)
    n_a = np.ascontiguousarray(n_in[:, 0:3])
    n_w = np.ascontiguousarray(n_in[:, 3:6])
    add_block(f, _N_RO, _N_RO, d_d)
    add_block(fp, _N_RO, NP_T, d_p)
    add_block(fp, _N_RO, NP_T + 63, d_e)
    # IMU output dispersions
    x_th, x_a, x_f, x_e, x_b = accel_output_partials(q, a_i, z3, z3, z3, z3)
    if accel_on:
        na_xa = mm(n_a, x_a)
        nad = mm(na_xa, d_acom)
        add_block(f, _N_RO, _T_TH, mm(n_a, x_th) + mm(na_xa, d_th))
        add_block(f, _N_RO, _N_R, mm(nad, c_r))
        add_block(f, _N_RO, _N_V, mm(nad, c_v))
        add_block(f, _N_RO, _N_TH, mm(nad, c_th))
        add_block(fp, _N_RO, c_tf, mm(na_xa, d_f))
        add_block(fp, _N_RO, c_te, mm(na_xa, d_eps))
        add_block(fp, _N_RO, c_tb, mm(na_xa, d_b))
        add_block(fp, _N_RO, c_af, mm(n_a, x_f))
        add_block(fp, _N_RO, c_ae, mm(n_a, x_e))
        add_block(fp, _N_RO, c_ab, mm(n_a, x_b))
        set_block(b, _N_RO, ni_ng, na_xa)
        set_block(b, _N_RO, ni_thr, mm(na_xa, d_b))
        set_block(b, _N_RO, ni_acc, n_a)
    add_block(f, _N_RO, _T_W, mm(n_w, y_w))
    add_block(fp, _N_RO, c_gf, mm(n_w, y_f))
    add_block(fp, _N_RO, c_ge, mm(n_w, y_e))
    add_block(fp, _N_RO, c_gb, mm(n_w, y_b))
    set_block(b, _N_RO, ni_gyr, n_w)
    # ---- onboard model (navigation layout)
    fh_dp = np.empty((d_p.shape[0], d_p.shape[1] + d_e.shape[1]))
    fh_dp[:, :d_p.shape[1]] = d_p
    fh_dp[:, d_p.shape[1]:] = d_e
    sh = imu_noise_density(xn, a_l, w, s_accel, s_gyro, accel_on)
    if not accel_on:
        for i in range(3):
            sh[_NAV_V0 + i, _NAV_V0 + i] += s_nongrav
    return f, fp, b, np.ascontiguousarray(d_d), fh_dp, sh



@njit(cache=True, nogil=True)
def _row_means(x, k0, k1):
    """``x[k0[j]:k1[j]].mean(axis=0)`` for every ``j`` (rows summed in order), (n, m)."""
    n, m = k0.size, x.shape[1]
    out = np.zeros((n, m))
    for j in range(n):
        for k in range(k0[j], k1[j]):
            for i in range(m):
                out[j, i] += x[k, i]
        cnt = k1[j] - k0[j]
        for i in range(m):
            out[j, i] = out[j, i] / cnt
    return out


@njit(cache=True, nogil=True)
def _distance_rates(d, r, v):
    """The terrain state's rate :func:`distance_rate` at the surface-relative speed of
    each nominal state (rows of ``r`` (m), ``v`` (m/s))."""
    out = np.empty(r.shape[0])
    for k in range(r.shape[0]):
        out[k] = distance_rate(d, relative_speed(r[k], v[k], OMEGA_MOON))
    return out


@njit(cache=True, nogil=True)
def _assemble_steps(q, r, v, w, a_i, t_nom, xn, thrusting, accel_on, inv_tau_h, model):
    """:func:`_assemble_step` of every interval (inputs and outputs stacked on axis 0)."""
    n = q.shape[0]
    f = np.empty((n, ND, ND))
    fp = np.empty((n, ND, NP_T + NP_N))
    b = np.empty((n, ND, 18))
    d_d = np.empty((n, ND_N, ND_N))
    fh_dp = np.empty((n, ND_N, NP_N))
    sh = np.empty((n, ND_N, ND_N))
    for k in range(n):
        fk, fpk, bk, ddk, fhk, shk = _assemble_step(q[k], r[k], v[k], w[k], a_i[k], t_nom[k],
                                                    xn[k], thrusting[k], accel_on[k],
                                                    inv_tau_h[k], model)
        f[k] = fk
        fp[k] = fpk
        b[k] = bk
        d_d[k] = ddk
        fh_dp[k] = fhk
        sh[k] = shk
    return f, fp, b, d_d, fh_dp, sh


#: Sensors whose rows :meth:`LinearModel.measurement_stack` takes from :func:`_rows_stack`
_BATCHED = np.array([STARCAM, ALTIMETER, VELOCIMETER], dtype=np.int64)


@njit(cache=True, nogil=True)
def _rows_stack(code, xt, xn, q_t, q_f, vel_t, vel_f):
    """Rows of the star-camera, altimeter and velocimeter events ``code`` (ne,) at stacked
    full states (:mod:`lunarnav.models.measurements`, as :meth:`LinearModel.measurement`):
    rows ``m`` (ne,), H truth (ne, MAX_ROWS, 84) and H nav (ne, MAX_ROWS, 81), zero-padded."""
    ne = xt.shape[0]
    m = np.zeros(ne, dtype=np.int64)
    ht = np.zeros((ne, MAX_ROWS, _N_TRUTH))
    hn = np.zeros((ne, MAX_ROWS, _N_NAV))
    for k in range(ne):
        if code[k] == STARCAM:
            _, a = meas.starcam_truth_rows(xt[k], q_t)
            _, b = meas.starcam_nav_rows(xn[k], q_f)
        elif code[k] == ALTIMETER:
            _, a = meas.altimeter_truth_rows(xt[k], 0.0, RHO_MOON)
            _, b = meas.altimeter_nav_rows(xn[k], 0.0, RHO_MOON)
        else:
            _, a = meas.velocimeter_truth_rows(xt[k], vel_t, OMEGA_MOON)
            _, b = meas.velocimeter_nav_rows(xn[k], vel_f, OMEGA_MOON)
        r = a.shape[0]
        m[k] = r
        ht[k, :r] = a
        hn[k, :r] = b
    return m, ht, hn
