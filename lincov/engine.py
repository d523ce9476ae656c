"""The LinCov engine: augmented closed-loop covariance along the nominal.

One run propagates, from deorbit to landing,

* ``C``: the 165 x 165 covariance of ``[truth dispersions; navigation dispersions]``
  (structured order, :mod:`lincov.model`),
* ``P_hat``: the onboard covariance (81 x 81) that gives the Kalman gains,
* optionally one covariance per error source (the error budget): with the gains of the
  full run every source propagates linearly, and the contributions sum exactly to ``C``.

Measurement events, operating ranges and modes come from the same
:class:`flight_sw.schedule.Schedule` as the Monte Carlo. At a measurement
``dx_hat+ = dx_hat- + K_hat (H dx + nu - H_hat dx_hat-)``: the augmented covariance takes a
Joseph-form update ``(I + L H_aug) C (I + L H_aug)^T + L R L^T`` with ``L = [0; K_hat]``,
``H_aug = [H, -H_hat]``, valid for any gain.

Only the blocks that are asked for are kept at the output times (position, velocity,
attitude and site-relative position; never the 165 x 165 history).
"""

import time
from dataclasses import dataclass, field

import numpy as np

from flight_sw.schedule import SENSORS, build_schedule
from lincov.model import NOISE_INPUTS, LinearModel
from lunarnav.covariance import (discretize, joseph_update, kalman_gain, markov_q, process_noise,
                                 propagate)
from lunarnav.states import TRUTH

#: Error sources of the budget: initial-covariance blocks (truth layout), Markov blocks with
#: driving noise, dense noise inputs, measurement-noise sensors, and reset ownership.
SOURCES = {
    "initial_state": dict(init=("r", "v", "theta", "omega")),
    "map_tie": dict(init=("r_o",)),
    "gravity": dict(init=("eps_grav",), markov=("eps_grav",)),
    "map": dict(init=("eps_map",), markov=("eps_map",), resets=("map",)),
    "nongrav": dict(noise=("nongrav",)),
    "attitude_disturbance": dict(noise=("angular",)),
    "actuators": dict(init=("thrust", "torque"), markov=("thrust", "torque"),
                      noise=("thrust", "torque")),
    "accel": dict(init=("accel",), markov=("accel",)),
    "accel_noise": dict(noise=("accel",)),
    "gyro": dict(init=("gyro",), markov=("gyro",)),
    "gyro_noise": dict(noise=("gyro",)),
    "starcam": dict(init=("starcam",), markov=("starcam",)),
    "starcam_noise": dict(sensors=("star_camera",)),
    "altimeter": dict(init=("alt",), markov=("alt",), resets=("terrain",)),
    "altimeter_noise": dict(sensors=("altimeter",)),
    "velocimeter": dict(init=("vel",), markov=("vel",)),
    "velocimeter_noise": dict(sensors=("velocimeter",)),
    "trn_position": dict(init=("trnpos",), markov=("trnpos",)),
    "trn_position_noise": dict(sensors=("trn_position",)),
    "trn_angles": dict(init=("trnang",), markov=("trnang",)),
    "trn_angles_noise": dict(sensors=("trn_angles",)),
}

#: Budget groups of the paper's figures (Figs. 3-6 and A1-A10) in terms of SOURCES.
GROUPS = {
    "inertial": {
        "gravity": ("gravity",),
        "nongrav": ("nongrav", "attitude_disturbance", "actuators"),
        "initial_state": ("initial_state",),
        "instruments": ("accel", "accel_noise", "gyro", "gyro_noise", "starcam", "starcam_noise",
                        "altimeter", "altimeter_noise", "velocimeter", "velocimeter_noise"),
        "map_and_trn": ("map", "map_tie", "trn_position", "trn_position_noise", "trn_angles",
                        "trn_angles_noise"),
    },
    "trn": {
        "map": ("map",),
        "map_tie": ("map_tie",),
        "inertial_instruments": ("accel", "accel_noise", "gyro", "gyro_noise", "starcam",
                                 "starcam_noise", "altimeter", "altimeter_noise", "velocimeter",
                                 "velocimeter_noise"),
        "trn_instrument": ("trn_position", "trn_position_noise", "trn_angles",
                           "trn_angles_noise"),
        "other": ("initial_state", "gravity", "nongrav", "attitude_disturbance", "actuators"),
    },
}

_OUT = ("r", "v", "theta", "rel")


@dataclass
class LinCovResult:
    """Covariance histories at the output times (inertial axes; see :meth:`lvlh`).

    ``nav_error``, ``dispersion``, ``onboard``: (n_out, 12, 12) covariances of the
    stacked vectors (position, velocity, attitude, site-relative position) of the
    true navigation error, the truth dispersion and the onboard estimate. ``budget``:
    {source: (n_out, 12, 12) nav-error contribution} when requested.
    """

    scenario: object
    nominal: object
    schedule: object
    t: np.ndarray
    ticks: np.ndarray
    nav_error: np.ndarray
    dispersion: np.ndarray
    onboard: np.ndarray
    lvlh: np.ndarray                     # (n_out, 3, 3) T_i^lvlh of the nominal
    budget: dict = field(default_factory=dict)
    budget_dispersion: dict = field(default_factory=dict)
    consistency: np.ndarray = None       # (n_out,) max normalized |E - P_hat| (flight = truth check)
    runtime_s: float = 0.0
    n_steps: int = 0
    n_updates: int = 0

    def index_at(self, t):
        """Index of the output time nearest ``t`` (s)."""
        return int(np.argmin(np.abs(self.t - t)))

    def _rot(self):
        n = self.t.size
        r = np.zeros((n, 12, 12))
        for k in range(4):
            r[:, 3 * k:3 * k + 3, 3 * k:3 * k + 3] = self.lvlh if k != 2 else np.eye(3)
        return r

    def in_lvlh(self, cov):
        """Rotate a (n_out, 12, 12) history to LVLH (attitude stays in body axes)."""
        r = self._rot()
        return r @ cov @ np.transpose(r, (0, 2, 1))

    def sigma_lvlh(self, what="nav_error"):
        """(n_out, 12) 1-sigma per component in LVLH: r (dr, ct, alt), v, theta (body), rel."""
        cov = getattr(self, what) if isinstance(what, str) else what
        return np.sqrt(np.maximum(np.diagonal(self.in_lvlh(cov), axis1=1, axis2=2), 0.0))

    def rss3(self, what="nav_error", block="r"):
        """(n_out,) 3-sigma RSS of a block: ``3 sqrt(trace)`` of its 3 x 3 covariance."""
        cov = getattr(self, what) if isinstance(what, str) else what
        k = _OUT.index(block)
        sub = cov[:, 3 * k:3 * k + 3, 3 * k:3 * k + 3]
        return 3.0 * np.sqrt(np.maximum(np.trace(sub, axis1=1, axis2=2), 0.0))

    def event_values(self, what="nav_error", block="r"):
        """3-sigma RSS at PDI, end of braking and landing."""
        v = self.rss3(what, block)
        ev = self.nominal.events
        return {k: float(v[self.index_at(ev[e])]) for k, e in
                (("pdi", "pdi"), ("braking_end", "braking_end"), ("landing", "landing"))}


def source_masks(model, sources):
    """Per budget source: initial covariance (structured), Markov-noise mask, noise columns,
    sensors whose measurement noise it owns, resets it owns."""
    c0_truth = model.initial_truth_covariance("truth")
    out = {}
    n_aug = model.n_aug
    for name in sources:
        spec = SOURCES[name]
        idx = np.concatenate([TRUTH.index(b) for b in spec.get("init", ())] or [np.zeros(0, int)])
        c0 = np.zeros((n_aug, n_aug))
        if idx.size:
            sidx = model.truth_in_struct[idx]
            c0[np.ix_(sidx, sidx)] = c0_truth[np.ix_(idx, idx)]
        mk = np.zeros(n_aug - model.nd)
        for b in spec.get("markov", ()):
            mk[TRUTH.index(b) - TRUTH["params"].start] = 1.0
        cols = np.concatenate([np.arange(NOISE_INPUTS[n].start, NOISE_INPUTS[n].stop)
                               for n in spec.get("noise", ())] or [np.zeros(0, int)])
        out[name] = dict(c0=c0, markov=mk, cols=cols.astype(int),
                         sensors=tuple(SENSORS.index(s) for s in spec.get("sensors", ())),
                         resets=spec.get("resets", ()))
    return out


def _reset_state(c, idx, var):
    """Fresh independent draw of the states ``idx`` (zero cross-covariances)."""
    c[idx, :] = 0.0
    c[:, idx] = 0.0
    if var is not None:
        c[idx, idx] = var


def event_ticks(schedule, max_step_coast, max_step_powered, extra=()):
    """Propagation grid: every measurement, output, mode change and reset tick, subdivided so
    that no interval exceeds the phase's longest step."""
    step = schedule.step
    n = schedule.n_ticks
    mode = schedule.accel_on.astype(int) * 2 + schedule.thrusting.astype(int)
    changes = np.nonzero(np.diff(mode))[0] + 1
    base = np.unique(np.concatenate([[0, n], schedule.meas_tick, schedule.output_ticks, changes,
                                     [x for x in extra if 0 < x <= n]]).astype(np.int64))
    ticks = [0]
    for a, b in zip(base[:-1], base[1:]):
        mx = max_step_powered if schedule.thrusting[min(a, n - 1)] else max_step_coast
        k = max(1, int(np.ceil((b - a) * step / mx - 1e-9)))
        sub = np.round(np.linspace(a, b, k + 1)).astype(int)[1:]
        ticks.extend(int(x) for x in sub)
    return np.unique(np.array(ticks, dtype=np.int64))


def propagate_covariances(model, schedule, ticks, masks=None, check_consistency=False,
                          start=None, stop_tick=None, on_tick=None):
    """The covariance loop of LinCov, generic over the model (see :class:`lincov.model.LinearModel`).

    Parameters
    ----------
    model : provides ``nd``, ``nd_nav``, ``n_aug``, ``truth_in_struct``, ``nav_in_struct``,
        ``nav_in_truth``, the selectors ``sel_err``, ``sel_disp``, ``sel_onb``, ``m_err``,
        ``step(t0, t1, accel_on, thrusting)``, ``measurement(tick, sensor)``,
        ``initial_truth_covariance(which)``, ``resets`` ({tick: [Reset]}) and ``lvlh_at(t)``
    schedule : flight_sw.schedule.Schedule
    ticks : propagation grid (from :func:`event_ticks`)
    masks : budget sources (from :func:`source_masks`) or None
    start : optional ``(tick, c, p_hat, c_src)`` state to start from (copied)
    stop_tick : stop after processing this tick (returns the state there)
    on_tick : optional callback ``f(tick, c, p_hat)`` after each processed tick

    Returns
    -------
    dict with the output histories and the final state.
    """
    masks = masks or {}
    step = schedule.step
    nd, nd_nav = model.nd, model.nd_nav
    if start is None:
        c = np.zeros((model.n_aug, model.n_aug))
        ti = model.truth_in_struct
        c[np.ix_(ti, ti)] = model.initial_truth_covariance("truth")
        p0f = model.initial_truth_covariance("filter")
        p_hat = p0f[np.ix_(model.nav_in_truth, model.nav_in_truth)].copy()
        c_src = {b: masks[b]["c0"].copy() for b in masks}
        t0_tick = 0
    else:
        t0_tick, c, p_hat, c_src = start
        c, p_hat = c.copy(), p_hat.copy()
        c_src = {b: v.copy() for b, v in c_src.items()}
    ticks = ticks[ticks >= t0_tick]
    if stop_tick is not None:
        ticks = ticks[ticks <= stop_tick]
    out_ticks = schedule.output_ticks[(schedule.output_ticks >= t0_tick)]
    if stop_tick is not None:
        out_ticks = out_ticks[out_ticks <= stop_tick]
    n_out = out_ticks.size
    out_pos = {int(k): i for i, k in enumerate(out_ticks)}
    no = model.sel_err.shape[0]
    nav_err = np.zeros((n_out, no, no))
    disp = np.zeros((n_out, model.sel_disp.shape[0], model.sel_disp.shape[0]))
    onb = np.zeros((n_out, model.sel_onb.shape[0], model.sel_onb.shape[0]))
    lvlh = np.zeros((n_out, 3, 3))
    bud = {b: np.zeros_like(nav_err) for b in masks}
    bud_d = {b: np.zeros_like(disp) for b in masks}
    cons = np.zeros(n_out) if check_consistency else None
    meas_start = np.searchsorted(schedule.meas_tick, ticks, side="left")
    meas_stop = np.searchsorted(schedule.meas_tick, ticks, side="right")

    def record(i, tick):
        se, sd = model.sel_err, model.sel_disp
        nav_err[i] = se @ c @ se.T
        disp[i] = sd @ c @ sd.T
        onb[i] = model.sel_onb @ p_hat @ model.sel_onb.T
        lvlh[i] = model.lvlh_at(tick * step)
        for b in masks:
            bud[b][i] = se @ c_src[b] @ se.T
            bud_d[b][i] = sd @ c_src[b] @ sd.T
        if cons is not None:
            e = model.m_err @ c @ model.m_err.T
            d = np.sqrt(np.maximum(np.outer(np.diag(p_hat), np.diag(p_hat)), 0.0))
            ok = d > 0
            cons[i] = float(np.max(np.abs(e - p_hat)[ok] / d[ok])) if ok.any() else 0.0

    n_steps = n_upd = 0
    if int(ticks[0]) in out_pos:
        record(out_pos[int(ticks[0])], int(ticks[0]))
    for j in range(1, ticks.size):
        a, b = int(ticks[j - 1]), int(ticks[j])
        dt = (b - a) * step
        s = model.step(a * step, b * step, bool(schedule.accel_on[a]), bool(schedule.thrusting[a]))
        s_dd = (s.b_w * s.s_w) @ s.b_w.T
        phi_dd, phi_dp, phi_p, q_dd = discretize(s.f_dd, s.f_dp, s.lam, s_dd, dt)
        q_p = markov_q(phi_p, s.var_p)
        propagate(c, nd, phi_dd, phi_dp, phi_p, q_dd, q_p)
        ph_dd, ph_dp, ph_p, qh_dd = discretize(s.fh_dd, s.fh_dp, s.lam_h, s.sh_dd, dt)
        propagate(p_hat, nd_nav, ph_dd, ph_dp, ph_p, qh_dd, markov_q(ph_p, s.var_h))
        for name, mk in masks.items():
            if mk["cols"].size:
                bw = s.b_w[:, mk["cols"]]
                qs = process_noise(s.f_dd, (bw * s.s_w[mk["cols"]]) @ bw.T, dt)
            else:
                qs = np.zeros((nd, nd))
            propagate(c_src[name], nd, phi_dd, phi_dp, phi_p, qs, q_p * mk["markov"])
        n_steps += 1
        # resets at tier switches: fresh independent draws, owned by one source
        for rs in model.resets.get(b, ()):
            _reset_state(c, rs.truth_struct, rs.var_truth)
            _reset_state(c, rs.nav_struct, None)
            for name, mk in masks.items():
                own = rs.owner in mk["resets"]
                _reset_state(c_src[name], rs.truth_struct, rs.var_truth if own else None)
                _reset_state(c_src[name], rs.nav_struct, None)
            _reset_state(p_hat, rs.nav_index, rs.var_filter)
        # measurements at tick b
        for e in range(meas_start[j], meas_stop[j]):
            sensor = int(schedule.meas_sensor[e])
            m = model.measurement(b, sensor)
            k_hat, _, _ = kalman_gain(p_hat, m.h_nav, m.r_filter)
            p_hat = joseph_update(p_hat, k_hat, m.h_nav, m.r_filter)
            ell = np.zeros((model.n_aug, k_hat.shape[1]))
            ell[model.nav_in_struct] = k_hat
            c = joseph_update(c, -ell, m.h_aug, m.r_truth)
            zero_r = np.zeros_like(m.r_truth)
            for name, mk in masks.items():
                r_s = m.r_truth if sensor in mk["sensors"] else zero_r
                c_src[name] = joseph_update(c_src[name], -ell, m.h_aug, r_s)
            n_upd += 1
        if b in out_pos:
            record(out_pos[b], b)
        if on_tick is not None:
            on_tick(b, c, p_hat)
    return dict(t=schedule.times(out_ticks), ticks=out_ticks, nav_error=nav_err, dispersion=disp,
                onboard=onb, lvlh=lvlh, budget=bud, budget_dispersion=bud_d, consistency=cons,
                n_steps=n_steps, n_updates=n_upd,
                state=(int(ticks[-1]), c, p_hat, c_src))


def prepare(scenario, nominal=None, max_step_coast=2.0, max_step_powered=1.0):
    """Build (nominal, schedule, model, ticks) for a scenario."""
    if nominal is None:
        from truth_sim.reference import build_nominal

        nominal = build_nominal(scenario)
    sched = build_schedule(scenario, nominal)
    model = LinearModel(scenario, nominal, sched)
    ticks = event_ticks(sched, max_step_coast, max_step_powered, extra=tuple(model.resets))
    model.precompute(np.concatenate([0.5 * (ticks[1:] + ticks[:-1]) * sched.step,
                                     ticks * sched.step, [nominal.t[0]]]))
    return nominal, sched, model, ticks


def run_lincov(scenario, *, nominal=None, budget=None, max_step_coast=2.0, max_step_powered=1.0,
               check_consistency=False):
    """Run LinCov on ``scenario`` from deorbit to landing.

    Parameters
    ----------
    scenario : lunarnav.scenario.Scenario
    nominal : NominalTrajectory, optional (built with truth_sim.reference.build_nominal)
    budget : None, True (every source of :data:`SOURCES`) or an iterable of source names
    max_step_coast, max_step_powered : longest propagation interval (s)
    check_consistency : record the flight = truth check at each output

    Returns
    -------
    LinCovResult
    """
    t_start = time.perf_counter()
    if budget is True:
        budget = tuple(SOURCES)
    budget = tuple(budget or ())
    for b in budget:
        if b not in SOURCES:
            raise ValueError(f"budget: unknown error source {b!r}; known: {', '.join(SOURCES)}")
    nominal, sched, model, ticks = prepare(scenario, nominal, max_step_coast, max_step_powered)
    masks = source_masks(model, budget)
    out = propagate_covariances(model, sched, ticks, masks, check_consistency)
    out.pop("state")
    return LinCovResult(scenario=scenario, nominal=nominal, schedule=sched,
                        runtime_s=time.perf_counter() - t_start, **out)
