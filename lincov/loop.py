"""The LinCov loop: propagate, update and reset the augmented and onboard covariances.

The pieces (:func:`initial_state`, :func:`discretize_intervals`, :func:`propagate_interval`,
:func:`update`, :func:`apply_resets`, :class:`Reuse`, :class:`Trial`) and the loop that
strings them along the event grid (:func:`propagate_covariances`): in Python one interval
at a time when a hook asks for it, else in one compiled loop (:func:`_run_intervals`) fed
chunk by chunk, the next chunk's inputs computed on another thread (:func:`overlap`).
:mod:`lincov.engine` documents the method and its cost.
"""

import contextlib
import math
import threading
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from types import SimpleNamespace
from typing import NamedTuple

import numpy as np
from numba import njit

from lincov import parallel
from lincov.budget import _Budget, _NoBudget, _support, reset_state
from lunarnav.covariance import (csr_rows, density_stack, joseph_stack, joseph_update_inplace,
                                 kalman_update_inplace, markov_q, propagate, propagate_stack,
                                 psi_propagate, psi_update, select_blocks, select_sparse,
                                 select_stack)
from lunarnav.discretize import discretize_many


# ---------------------------------------------------------------- pieces of the loop
def initial_state(model, masks=None):
    """The state of the loop at deorbit: ``(0, C, P_hat, {source: C0_s})``.

    ``C`` (n_aug, n_aug) structured order, ``P_hat`` (81, 81) navigation layout; the
    filter's initial covariance is its model of the truth one.
    """
    c = np.zeros((model.n_aug, model.n_aug))
    ti = model.truth_in_struct
    c[np.ix_(ti, ti)] = model.initial_truth_covariance("truth")
    p0f = model.initial_truth_covariance("filter")
    p_hat = p0f[np.ix_(model.nav_in_truth, model.nav_in_truth)].copy()
    return 0, c, p_hat, {b: masks[b]["c0"] for b in (masks or {})}


class Interval(NamedTuple):
    """One propagation interval, discretized (structured order, :mod:`lunarnav.covariance`).

    ``q_dd`` is the dense-block noise of ``C``; ``q_src`` (n_groups, nd, nd) its parts per
    budget noise group (:meth:`_Budget.noise_densities`), ``q_dd`` alone without a budget.
    ``var_p`` (n_aug - nd,) and ``var_h`` (69,) are the steady-state Markov variances
    (truth, filter) that set the driving noise.
    """

    phi_dd: np.ndarray
    phi_dp: np.ndarray
    phi_p: np.ndarray
    q_dd: np.ndarray
    q_src: np.ndarray
    var_p: np.ndarray
    ph_dd: np.ndarray
    ph_dp: np.ndarray
    ph_p: np.ndarray
    qh_dd: np.ndarray
    var_h: np.ndarray


def discretize_intervals(model, schedule, a, b, budget=None):
    """The intervals of the ticks ``[a[k], b[k]]``: an :class:`Interval` whose fields are
    stacked on a leading axis of intervals.

    The models of all intervals come from one :meth:`lincov.model.LinearModel.steps`; each
    interval takes one :func:`lunarnav.discretize.discretize_multi` pass for the truth model
    and every noise group of ``budget`` (a :class:`_Budget` or None), one for the onboard
    model (:func:`lunarnav.covariance.discretize_many`).
    """
    a = np.asarray(a, dtype=np.int64)
    b = np.asarray(b, dtype=np.int64)
    step = schedule.step
    dt = (b - a) * step
    if hasattr(model, "steps"):
        s = model.steps(a * step, b * step, schedule.accel_on[a], schedule.thrusting[a])
    else:
        s = _stacked_steps(model, a * step, b * step, schedule.accel_on[a],
                           schedule.thrusting[a])
    if budget is None:
        dens = np.matmul(s.b_w * s.s_w, np.transpose(s.b_w, (0, 2, 1)))[:, None]
    else:
        # the total is the sum of the sources' noise and of the inputs no source owns
        group, n_groups = budget.noise_groups(s.b_w.shape[2])
        dens = _densities(s.b_w, s.s_w, group, n_groups)
    phi_dd, phi_dp, phi_p, q_src = discretize_many(s.f_dd, s.f_dp, s.lam, dens, dt)
    q_dd = q_src[:, 0] if budget is None else q_src.sum(axis=1)
    ph_dd, ph_dp, ph_p, qh = discretize_many(s.fh_dd, s.fh_dp, s.lam_h, s.sh_dd[:, None], dt)
    return Interval(phi_dd, phi_dp, phi_p, q_dd, q_src, s.var_p, ph_dd, ph_dp, ph_p, qh[:, 0],
                    s.var_h)


def _stacked_steps(model, t0, t1, accel_on, thrusting):
    """The ``step`` of each interval of a model without ``steps``, fields stacked."""
    ss = [model.step(float(x), float(y), bool(p), bool(q))
          for x, y, p, q in zip(t0, t1, accel_on, thrusting)]
    names = ("f_dd", "f_dp", "lam", "b_w", "var_p", "fh_dd", "fh_dp", "lam_h", "sh_dd", "var_h")
    out = {f: np.array([getattr(x, f) for x in ss], dtype=float) for f in names}
    return SimpleNamespace(s_w=np.asarray(ss[0].s_w, dtype=float), **out)


def discretize_interval(model, schedule, a, b, budget=None):
    """:class:`Interval` of the ticks ``[a, b]`` (:func:`discretize_intervals` of one)."""
    return Interval(*(x[0] for x in discretize_intervals(model, schedule, [a], [b], budget)))


@njit(cache=True, nogil=True)
def _densities(b_w, s_w, group, n_groups):
    """:func:`lunarnav.covariance.density_stack` of every interval: (n, n_groups, nd, nd)."""
    n, nd = b_w.shape[0], b_w.shape[1]
    out = np.empty((n, n_groups, nd, nd))
    for k in range(n):
        out[k] = density_stack(b_w[k], s_w, group, n_groups)
    return out


class Reuse:
    """Discretized intervals and linearized measurements kept across runs of one model.

    Neither depends on the covariances, so runs that share a model and grid intervals
    (the trials of a study) compute each once. Intervals are kept with and without a
    budget (its noise groups): the runs that share one :class:`Reuse` and have a budget
    have the same ``masks``.
    """

    def __init__(self):
        self.intervals = {}
        self.measurements = {}
        self.rows = {}

    def interval(self, model, schedule, a, b, budget):
        key = (a, b, budget is None)
        hit = self.intervals.get(key)
        if hit is None:
            hit = self.intervals[key] = discretize_interval(model, schedule, a, b, budget)
        return hit

    def measurement(self, model, tick, sensor):
        hit = self.measurements.get((tick, sensor))
        if hit is None:
            hit = self.measurements[(tick, sensor)] = model.measurement(tick, sensor)
        return hit

    def interval_stack(self, model, schedule, a, b, budget):
        """The :class:`Interval` of the ticks ``[a[k], b[k]]`` stacked, as
        :func:`discretize_intervals`; those not kept yet are discretized together."""
        flag = budget is None
        keys = [(int(x), int(y), flag) for x, y in zip(a, b)]
        miss = [k for k, key in enumerate(keys) if key not in self.intervals]
        if miss:
            new = discretize_intervals(model, schedule, np.asarray(a)[miss], np.asarray(b)[miss],
                                       budget)
            for r, k in enumerate(miss):
                self.intervals[keys[k]] = Interval(*(x[r] for x in new))
        return Interval(*(np.stack(f) for f in zip(*(self.intervals[key] for key in keys))))

    def measurement_stack(self, model, schedule, ticks, sensors):
        """:func:`_measurement_stack` of the events ``(ticks[e], sensors[e])``; those not
        kept yet are linearized together."""
        keys = [(int(t), int(s)) for t, s in zip(ticks, sensors)]
        miss = [k for k, key in enumerate(keys) if key not in self.rows]
        if miss:
            rows, h_aug, h_nav, r_t, r_f = _measurement_stack(
                model, schedule, np.asarray(ticks)[miss], np.asarray(sensors)[miss])
            for r, k in enumerate(miss):
                m = int(rows[r])
                self.rows[keys[k]] = (m, h_aug[r, :m], h_nav[r, :m], r_t[r, :m, :m],
                                      r_f[r, :m, :m])
        items = [self.rows[key] for key in keys]
        ne, mx = len(items), max([it[0] for it in items] or [1])
        rows = np.array([it[0] for it in items], dtype=np.int64)
        h_aug = np.zeros((ne, mx, model.n_aug))
        h_nav = np.zeros((ne, mx, model.nav_in_struct.size))
        r_t = np.zeros((ne, mx, mx))
        r_f = np.zeros((ne, mx, mx))
        for e, (m, ha, hn, rt, rf) in enumerate(items):
            h_aug[e, :m], h_nav[e, :m], r_t[e, :m, :m], r_f[e, :m, :m] = ha, hn, rt, rf
        return rows, h_aug, h_nav, r_t, r_f


def _with_trial(iv, meas, sensors, trial):
    """``(iv, meas)`` of :func:`_compiled_loop` with the :class:`Trial`'s Markov variances
    and noise covariances (in copies; unchanged without a trial)."""
    if trial is None:
        return iv, meas
    var_p, var_h = iv.var_p.copy(), iv.var_h.copy()
    var_p[:, trial.markov] = trial.var_truth
    var_h[:, trial.markov] = trial.var_filter
    rows, h_aug, h_nav, r_t, r_f = meas
    hit = np.flatnonzero(np.asarray(sensors) == trial.sensor)
    if hit.size:
        r_t, r_f = r_t.copy(), r_f.copy()
        for e in hit:
            m = int(rows[e])
            r_t[e, :m, :m] = trial.r_truth
            r_f[e, :m, :m] = trial.r_filter
    return iv._replace(var_p=var_p, var_h=var_h), (rows, h_aug, h_nav, r_t, r_f)


@dataclass(frozen=True)
class Trial:
    """A variant of the scenario's accuracies for one run (a study's trial instrument).

    ``markov`` indices into the Markov variances ``var_p`` and ``var_h`` of every
    :class:`Interval` take ``var_truth`` and ``var_filter``; the measurements of ``sensor``
    (code of :mod:`flight_sw.schedule`) take the noise covariances ``r_truth`` and
    ``r_filter`` (m, m).
    """

    sensor: int
    markov: np.ndarray
    var_truth: np.ndarray
    var_filter: np.ndarray
    r_truth: np.ndarray
    r_filter: np.ndarray

    def variances(self, var_p, var_h):
        vp, vh = var_p.copy(), var_h.copy()
        vp[self.markov] = self.var_truth
        vh[self.markov] = self.var_filter
        return vp, vh


def propagate_interval(model, iv, c, p_hat, budget, trial=None):
    """``C``, ``P_hat`` and the budget over one :class:`Interval` (in place)."""
    var_p, var_h = (iv.var_p, iv.var_h) if trial is None else trial.variances(iv.var_p, iv.var_h)
    q_p = markov_q(iv.phi_p, var_p)
    propagate(c, model.nd, iv.phi_dd, iv.phi_dp, iv.phi_p, iv.q_dd, q_p)
    propagate(p_hat, model.nd_nav, iv.ph_dd, iv.ph_dp, iv.ph_p, iv.qh_dd,
              markov_q(iv.ph_p, var_h))
    if budget is not None:
        budget.propagate(iv.phi_dd, iv.phi_dp, iv.phi_p, iv.q_src, q_p)


def apply_resets(resets, c, p_hat, budget):
    """Tier switches: fresh independent draws (:class:`lincov.model.Reset`), owned by one
    source of the budget."""
    for rs in resets:
        reset_state(c, rs.truth_struct, rs.var_truth)
        reset_state(c, rs.nav_struct, None)
        if budget is not None:
            budget.reset(rs)
        reset_state(p_hat, rs.nav_index, rs.var_filter)


def update(model, m, c, p_hat, budget, trial=None):
    """One measurement ``m`` (:class:`lincov.model.Measurement`): the onboard gain and
    Joseph update of ``P_hat``, then the Joseph update of ``C`` and of the budget with
    ``L = [0; K_hat]`` (in place); the noise is the ``trial``'s for its sensor."""
    if trial is not None and m.sensor == trial.sensor:
        r_truth, r_filter = trial.r_truth, trial.r_filter
    else:
        r_truth, r_filter = m.r_truth, m.r_filter
    k_hat = kalman_update_inplace(p_hat, np.ascontiguousarray(m.h_nav), r_filter)
    k_aug = np.zeros((model.n_aug, k_hat.shape[1]))
    k_aug[model.nav_in_struct] = -k_hat          # L = [0; K_hat], Joseph gain -L
    joseph_update_inplace(c, k_aug, m.h_aug, r_truth)
    if budget is not None:
        budget.update(k_aug, m.h_aug, r_truth, m.sensor)


class _Outputs:
    """The selected blocks at the output ticks of one run."""

    def __init__(self, model, out_ticks, names, check_consistency):
        self.model = model
        self.ticks = out_ticks
        self.pos = {int(k): i for i, k in enumerate(out_ticks)}
        n_out = out_ticks.size
        no, nd_, nh = (model.sel_err.shape[0], model.sel_disp.shape[0], model.sel_onb.shape[0])
        self.nav_err = np.zeros((n_out, no, no))
        self.disp = np.zeros((n_out, nd_, nd_))
        self.onb = np.zeros((n_out, nh, nh))
        self.lvlh = np.zeros((n_out, 3, 3))
        self.names = list(names)
        self.bud = np.zeros((len(self.names),) + self.nav_err.shape)
        self.bud_d = np.zeros((len(self.names),) + self.disp.shape)
        self.cons = np.zeros(n_out) if check_consistency else None
        self.se_cols, self.se_sel = _support(model.sel_err)
        self.sd_cols, self.sd_sel = _support(model.sel_disp)
        self.csr = [csr_rows(np.asarray(x, dtype=float))
                    for x in (model.sel_err, model.sel_disp, model.sel_onb)]
        self.me_csr = csr_rows(np.asarray(model.m_err, dtype=float)) if check_consistency else None

    def record(self, tick, step, c, p_hat, budget):
        i = self.pos.get(tick)
        if i is None:
            return
        se, sd, so = self.csr
        self.nav_err[i] = select_sparse(c, *se)
        self.disp[i] = select_sparse(c, *sd)
        self.onb[i] = select_sparse(p_hat, *so)
        self.lvlh[i] = self.model.lvlh_at(tick * step)
        if budget is not None:
            budget.select_into(self.se_cols, self.se_sel, self.bud, i)
            budget.select_into(self.sd_cols, self.sd_sel, self.bud_d, i)
        if self.cons is not None:
            e = select_sparse(c, *self.me_csr)
            d = np.sqrt(np.maximum(np.outer(np.diag(p_hat), np.diag(p_hat)), 0.0))
            ok = d > 0
            self.cons[i] = float(np.max(np.abs(e - p_hat)[ok] / d[ok])) if ok.any() else 0.0

    def result(self, schedule):
        return dict(t=schedule.times(self.ticks), ticks=self.ticks, nav_error=self.nav_err,
                    dispersion=self.disp, onboard=self.onb, lvlh=self.lvlh,
                    budget={b: self.bud[k] for k, b in enumerate(self.names)},
                    budget_dispersion={b: self.bud_d[k] for k, b in enumerate(self.names)},
                    consistency=self.cons)


def propagate_covariances(model, schedule, ticks, masks=None, check_consistency=False,
                          start=None, stop_tick=None, on_tick=None, reuse=None, trial=None,
                          on_update=None, outputs=True):
    """The covariance loop of LinCov, generic over the model (see :class:`lincov.model.LinearModel`).

    Per interval of ``ticks``: propagation (:func:`propagate_interval`), resets
    (:func:`apply_resets`), the measurements of the interval's end tick (:func:`update`)
    and the outputs.

    Parameters
    ----------
    model : provides ``nd``, ``nd_nav``, ``n_aug``, ``truth_in_struct``, ``nav_in_struct``,
        ``nav_in_truth``, the selectors ``sel_err``, ``sel_disp``, ``sel_onb``, ``m_err``,
        ``step(t0, t1, accel_on, thrusting)`` (or ``steps`` of arrays of them, as
        :meth:`lincov.model.LinearModel.steps`), ``measurement(tick, sensor)`` (optionally
        ``measurement_stack``),
        ``initial_truth_covariance(which)``, ``resets`` ({tick: [Reset]}) and ``lvlh_at(t)``
    schedule : flight_sw.schedule.Schedule
    ticks : propagation grid (from :func:`event_ticks`)
    masks : budget sources (from :func:`source_masks`, or groups of them) or None
    start : optional ``(tick, c, p_hat, c_src)`` state to start from (copied)
    stop_tick : stop after processing this tick (returns the state there)
    on_tick : optional callback ``f(tick, c, p_hat)`` after each processed tick (the arrays
        are updated in place afterwards: copy them to keep them)
    reuse : optional :class:`Reuse` holding (and receiving) the discretized intervals and
        the measurements (one per set of ``masks``)
    trial : optional :class:`Trial` replacing some Markov variances and one sensor's noise
    on_update : optional callback ``f(tick, measurement, c, p_hat, index)`` before each
        measurement update (``c`` and ``p_hat`` are updated in place afterwards; ``index``:
        the measurement's index in ``schedule.meas_tick``)
    outputs : record at every output tick (False: at the last tick only)

    Returns
    -------
    dict with the output histories and the final ``state`` ``(tick, c, p_hat, c_src)``.
    """
    masks = masks or {}
    step = schedule.step
    if start is None:
        t0_tick, c, p_hat, c_src = initial_state(model, masks)
    else:
        t0_tick, c, p_hat, c_src = start
    c, p_hat = np.array(c, dtype=float), np.array(p_hat, dtype=float)
    c_src = {b: np.asarray(v, dtype=float) for b, v in c_src.items()}
    budget = _Budget(model, masks, c_src) if masks else None
    keep = ticks >= t0_tick
    out_keep = schedule.output_ticks >= t0_tick
    if stop_tick is not None:
        keep &= ticks <= stop_tick
        out_keep &= schedule.output_ticks <= stop_tick
    ticks = ticks[keep]
    out = _Outputs(model, schedule.output_ticks[out_keep] if outputs else ticks[-1:], masks,
                   check_consistency)
    meas_start = np.searchsorted(schedule.meas_tick, ticks, side="left")
    meas_stop = np.searchsorted(schedule.meas_tick, ticks, side="right")
    out.record(int(ticks[0]), step, c, p_hat, budget)
    if on_tick is None and on_update is None:
        _compiled_loop(model, schedule, ticks, meas_start, meas_stop, c, p_hat, budget, out,
                       reuse, trial)
        n_steps = ticks.size - 1
        n_upd = int(np.sum(meas_stop[1:] - meas_start[1:]))
    else:
        n_steps, n_upd = _python_loop(model, schedule, ticks, meas_start, meas_stop, c, p_hat,
                                      budget, out, on_tick, reuse, trial, on_update)
    c_out = budget.covariances() if budget is not None else c_src
    return dict(out.result(schedule), n_steps=n_steps, n_updates=n_upd,
                state=(int(ticks[-1]), c, p_hat, c_out))


#: Intervals discretized at once (bounds the memory of the stacked matrices: ~50 kB each)
_CHUNK = 256
#: The first chunk of :func:`_compiled_loop`, shorter: the propagation starts sooner
_FIRST_CHUNK = 32


def _spans(n):
    """``(j0, j1)`` of the chunks of intervals ``1 .. n-1`` of :func:`_compiled_loop`."""
    cuts = [1] + list(range(1 + _FIRST_CHUNK, n, _CHUNK)) + [n]
    return [(a, b) for a, b in zip(cuts[:-1], cuts[1:]) if b > a]


def _chunks(ticks, reuse, model, schedule, budget):
    """``(j, Interval)`` for every interval ``j`` (ticks ``[j-1, j]``), discretized
    :data:`_CHUNK` at a time (or taken from ``reuse``)."""
    for j0 in range(1, ticks.size, _CHUNK):
        j1 = min(ticks.size, j0 + _CHUNK)
        if reuse is None:
            ivs = discretize_intervals(model, schedule, ticks[j0 - 1:j1 - 1], ticks[j0:j1],
                                       budget)
            for j in range(j0, j1):
                yield j, Interval(*(x[j - j0] for x in ivs))
        else:
            for j in range(j0, j1):
                yield j, reuse.interval(model, schedule, int(ticks[j - 1]), int(ticks[j]),
                                        budget)


def _python_loop(model, schedule, ticks, meas_start, meas_stop, c, p_hat, budget, out, on_tick,
                 reuse, trial, on_update):
    """The loop of :func:`propagate_covariances` one interval at a time (budgets and hooks)."""
    step = schedule.step
    n_steps = n_upd = 0
    for j, iv in _chunks(ticks, reuse, model, schedule, budget):
        b = int(ticks[j])
        propagate_interval(model, iv, c, p_hat, budget, trial)
        n_steps += 1
        apply_resets(model.resets.get(b, ()), c, p_hat, budget)
        for e in range(meas_start[j], meas_stop[j]):
            sensor = int(schedule.meas_sensor[e])
            m = model.measurement(b, sensor) if reuse is None else reuse.measurement(model, b,
                                                                                     sensor)
            if on_update is not None:
                on_update(b, m, c, p_hat, e)
            update(model, m, c, p_hat, budget, trial)
            n_upd += 1
        out.record(b, step, c, p_hat, budget)
        if on_tick is not None:
            on_tick(b, c, p_hat)
    return n_steps, n_upd


def _measurement_stack(model, schedule, ticks_of_events, sensors):
    """The measurements of several events stacked for :func:`_run_intervals`: rows ``m``
    (ne,), ``h_aug`` (ne, m_max, n_aug), ``h_nav`` (ne, m_max, 81), ``r_truth`` and
    ``r_filter`` (ne, m_max, m_max), zero-padded."""
    if hasattr(model, "measurement_stack"):
        return model.measurement_stack(ticks_of_events, sensors)
    ms = [model.measurement(int(t), int(s)) for t, s in zip(ticks_of_events, sensors)]
    ne = len(ms)
    mx = max([m.h_aug.shape[0] for m in ms] or [1])
    rows = np.array([m.h_aug.shape[0] for m in ms], dtype=np.int64)
    h_aug = np.zeros((ne, mx, model.n_aug))
    h_nav = np.zeros((ne, mx, model.nav_in_struct.size))
    r_t = np.zeros((ne, mx, mx))
    r_f = np.zeros((ne, mx, mx))
    for e, m in enumerate(ms):
        k = rows[e]
        h_aug[e, :k] = m.h_aug
        h_nav[e, :k] = m.h_nav
        r_t[e, :k, :k] = m.r_truth
        r_f[e, :k, :k] = m.r_filter
    return rows, h_aug, h_nav, r_t, r_f


#: Threads that compute the next chunks' intervals and measurements of a run while it
#: propagates (:func:`overlap`); 0: none.
OVERLAP = 1


#: Whether a budget's sources propagate on their own thread, a chunk behind the run
#: (:func:`_compiled_loop`), when :func:`overlap` allows a second thread.
SPLIT_BUDGET = True


def overlap():
    """Threads on which :func:`_compiled_loop` computes the next chunks' inputs while this
    one propagates the current chunk: :data:`OVERLAP` when this process may run on more
    than one core and is not a worker of a parallel study
    (:func:`lincov.parallel.in_worker`), whose workers already keep the cores busy; else
    0. Results are the same either way, bit for bit."""

    return OVERLAP if not parallel.in_worker() and parallel.default_workers() > 1 else 0


def _ahead(fn, args, threads, window=2):
    """``fn(*a)`` for every ``a`` of ``args``, in order. With ``threads`` > 0, that many
    other threads compute the items up to ``window`` ahead of the one the caller waits
    for (the compiled kernels release the GIL), and the caller, when the item it needs is
    still being computed, computes a later one no thread has started instead of waiting:
    the work shares itself between the caller's propagation and the inputs. Each item is
    computed once, by one thread, so the results do not depend on who computed it."""
    n = len(args)
    if threads < 1 or n < 2:
        for a in args:
            yield fn(*a)
        return

    state = [0] * n             # 0 not started, 1 being computed, 2 done
    results = [None] * n
    errors = [None] * n
    cond = threading.Condition()
    cursor = [0, False]         # the item the caller waits for; stop

    def claim(lo, hi):
        for i in range(lo, min(hi, n)):
            if state[i] == 0:
                state[i] = 1
                return i
        return -1

    def compute(i):
        try:
            r, e = fn(*args[i]), None
        except BaseException as exc:  # re-raised in the caller, in order
            r, e = None, exc
        with cond:
            results[i], errors[i], state[i] = r, e, 2
            cond.notify_all()

    def worker():
        while True:
            with cond:
                i = claim(cursor[0], cursor[0] + window + 1)
                while i < 0 and not cursor[1]:
                    cond.wait()
                    i = claim(cursor[0], cursor[0] + window + 1)
                if cursor[1]:
                    if i >= 0:
                        state[i] = 0
                    return
            compute(i)

    pool = [threading.Thread(target=worker, name="lincov-ahead", daemon=True)
            for _ in range(threads)]
    for t in pool:
        t.start()
    try:
        for k in range(n):
            while True:
                with cond:
                    if cursor[0] != k:
                        cursor[0] = k
                        cond.notify_all()
                    if state[k] == 2:
                        break
                    i = claim(k, k + 1) if state[k] == 0 else claim(k + 1, k + window + 1)
                    if i < 0:
                        cond.wait()
                        continue
                compute(i)
            r, e = results[k], errors[k]
            results[k] = None
            if e is not None:
                raise e
            yield r
    finally:
        with cond:
            cursor[1] = True
            cond.notify_all()
        for t in pool:
            t.join()


def _compiled_loop(model, schedule, ticks, meas_start, meas_stop, c, p_hat, budget, out,
                   reuse=None, trial=None):
    """The loop of :func:`propagate_covariances` without hooks: the intervals of one chunk
    (discretized together) and their measurements run in :func:`_run_intervals`, which
    hands back to Python for the resets and for the rare steps that change the budget's
    representation (:class:`_Budget` methods): a sensitivity source that becomes a
    covariance, an active set to widen. The next chunk's intervals and measurements are
    computed meanwhile on a second thread when :func:`overlap` allows it; with a
    :class:`Reuse`, those computed before are taken from it, and a :class:`Trial` takes
    its variances and noise in copies of them (:func:`_with_trial`)."""
    step = schedule.step
    n = ticks.size
    bud = _NoBudget(model) if budget is None else budget
    has_reset = np.array([int(t) in model.resets for t in ticks])
    slot = np.array([out.pos.get(int(t), -1) for t in ticks], dtype=np.int64)
    se, sd, so = out.csr
    check = out.cons is not None
    me = out.me_csr if check else (np.zeros(1, np.int64), np.zeros(0, np.int64), np.zeros(0))
    cons = out.cons if check else np.zeros(1)
    nav_in_struct = model.nav_in_struct.astype(np.int64)

    def inputs(j0, j1):    # neither depends on the covariances: computed ahead
        a, b = ticks[j0 - 1:j1 - 1], ticks[j0:j1]
        e0, e1 = int(meas_start[j0]), int(meas_stop[j1 - 1])
        m_ticks, m_sensors = schedule.meas_tick[e0:e1], schedule.meas_sensor[e0:e1]
        if reuse is None:
            iv = discretize_intervals(model, schedule, a, b, budget)
            meas = _measurement_stack(model, schedule, m_ticks, m_sensors)
        else:
            iv = reuse.interval_stack(model, schedule, a, b, budget)
            meas = reuse.measurement_stack(model, schedule, m_ticks, m_sensors)
        return (j0, j1, e0) + _with_trial(iv, meas, m_sensors, trial)

    none = bud if budget is None else _NoBudget(model)

    def run(mode, j0, j1, e0, iv, meas, k_log):
        """The intervals ``j0:j1`` in :func:`_run_intervals` (``mode`` as there), the
        budget's representation changes and the resets in Python."""
        b = none if mode == 1 else bud
        rows, h_aug, h_nav, r_t, r_f = meas
        sensor = schedule.meas_sensor[e0:e0 + rows.size].astype(np.int64)
        lo = (meas_start[j0:j1] - e0).astype(np.int64)
        hi = (meas_stop[j0:j1] - e0).astype(np.int64)
        k_out = np.zeros((model.n_aug, h_aug.shape[1]))
        j, stage, e = 0, 0, 0
        while True:
            nf = b.n_full
            status, j, e = _run_intervals(
                c, p_hat, model.nd, model.nd_nav, iv.phi_dd, iv.phi_dp, iv.phi_p, iv.q_dd,
                iv.q_src, iv.var_p, iv.ph_dd, iv.ph_dp, iv.ph_p, iv.qh_dd, iv.var_h, j, stage, e,
                has_reset[j0:j1], lo, hi, slot[j0:j1], *meas, sensor, nav_in_struct, *se, *sd,
                *so, out.nav_err, out.disp, out.onb, *me, cons, check, b.psi, b.pmask_psi,
                b.cs[:nf], b.idx[:nf], b.na[:nf], b.pos[:nf], b.qsel[:nf], b.pmask[:nf],
                b.sensors[:nf], b.flags[:nf], out.se_cols, out.se_sel, out.sd_cols, out.sd_sel,
                out.bud, out.bud_d, b.full_order, b.psi_order, b.psi_c0, b.psi_ranges, k_out,
                mode, k_log)
            if status == 0:
                return
            if status == 4:      # a measurement update to widen
                m = rows[e]
                budget.update_full(budget.flags[:nf].astype(np.bool_),
                                   np.ascontiguousarray(k_out[:, :m]), h_aug[e, :m],
                                   np.ascontiguousarray(r_t[e, :m, :m]), int(sensor[e]))
                stage, e = 2, e + 1
                continue
            q_p = markov_q(iv.phi_p[j], iv.var_p[j])
            args = (iv.phi_dd[j], iv.phi_dp[j], iv.phi_p[j], iv.q_src[j], q_p)
            if status == 1:      # a sensitivity source driven by noise
                budget.propagate(*args)
            elif status == 2:    # a propagation to widen
                budget.propagate_full(budget.flags[:nf].astype(np.bool_), *args)
            if has_reset[j0 + j]:
                resets = model.resets[int(ticks[j0 + j])]
                if mode == 2:
                    for rs in resets:
                        budget.reset(rs)
                else:
                    apply_resets(resets, c, p_hat, budget if mode == 0 else None)
            stage, e = 2, int(lo[j])

    # With a budget and a second core, the budget of a chunk runs on its own thread with
    # the gains of the chunk's run (mode 2) while the next chunk's C and P_hat propagate
    # (mode 1); the budget depends on them through the gains alone.
    split = SPLIT_BUDGET and budget is not None and overlap() > 0
    no_log = np.zeros((0, 0, 0))
    with contextlib.ExitStack() as stack:
        chunks = stack.enter_context(contextlib.closing(_ahead(inputs, _spans(n), overlap())))
        if split:
            pool = stack.enter_context(ThreadPoolExecutor(1, thread_name_prefix="lincov-budget"))
        pending = None
        for j0, j1, e0, iv, meas in chunks:
            if not split:
                run(0, j0, j1, e0, iv, meas, no_log)
                continue
            rows, h_aug = meas[0], meas[1]
            k_log = np.zeros((rows.size, nav_in_struct.size, h_aug.shape[1]))
            run(1, j0, j1, e0, iv, meas, k_log)
            if pending is not None:
                pending.result()         # at most one chunk of budget behind
            pending = pool.submit(run, 2, j0, j1, e0, iv, meas, k_log)
        if pending is not None:
            pending.result()
    for t, i in zip(ticks[1:], slot[1:]):
        if i >= 0:
            out.lvlh[i] = model.lvlh_at(int(t) * step)


@njit(cache=True, nogil=True)
def _run_intervals(c, p_hat, nd, nd_nav, phi_dd, phi_dp, phi_p, q_dd, q_src, var_p, ph_dd, ph_dp,
                   ph_p, qh_dd, var_h, j0, stage, e0, reset, lo, hi, slot, rows, h_aug, h_nav,
                   r_t, r_f, sensor, nav_in_struct, se_ptr, se_ind, se_val, sd_ptr, sd_ind,
                   sd_val, so_ptr, so_ind, so_val, nav_err, disp, onb, me_ptr, me_ind, me_val,
                   cons, check, psi, pmask_psi, cs, idx, na, pos, qsel, pmask, sensors, flags,
                   se_cols, se_sel, sd_cols, sd_sel, bud, bud_d, full_order, psi_order, psi_c0,
                   psi_ranges, k_out, mode, k_log):
    """:func:`propagate_interval`, :func:`update` and the outputs of consecutive intervals.

    ``mode`` 0 does all of it; 1 only ``C``, ``P_hat`` and their outputs, keeping each
    measurement's onboard gain in ``k_log[e]`` (pass an empty budget); 2 only the budget,
    with the gains of ``k_log`` (the budget needs nothing else of ``C`` or ``P_hat``).

    Interval ``j`` (stacked :class:`Interval` fields) propagates ``C``, ``P_hat`` and the
    budget (the arrays of :class:`_Budget`, empty without one), takes the measurements
    ``lo[j]:hi[j]`` (rows of the stacked :func:`_measurement_stack`) and records the
    selected blocks at output ``slot[j]`` (>= 0) of ``nav_err``, ``disp``, ``onb``, the
    budget's ``bud`` and ``bud_d`` (and ``cons`` if ``check``), all in place.

    Starts at interval ``j0``: at its beginning (``stage`` 0), after the propagation of
    ``C`` and ``P_hat`` (1) or at its measurement ``e0`` (2). Returns ``(status, j, e)``:
    0 when every interval is done, else where Python takes over (:meth:`_Budget.propagate`
    or :meth:`_Budget.propagate_full`, the resets, :meth:`_Budget.update_full` with the
    gain left in ``k_out``): 1 a sensitivity source whose Markov states receive driving
    noise (before the budget's propagation of ``j``), 2 sources flagged by
    :func:`lunarnav.covariance.propagate_stack`, 3 a reset at the end of ``j`` (the budget
    propagated), 4 sources flagged by :func:`lunarnav.covariance.joseph_stack` at
    measurement ``e`` (the other sources updated).
    """
    n = phi_dd.shape[0]
    n_aug = c.shape[0]
    nf = cs.shape[0]
    kc = psi.shape[1]
    n_psi = pmask_psi.shape[0]
    npar = phi_p.shape[1]
    todo = np.ones(nf, dtype=np.bool_)
    r_on = np.empty(nf, dtype=np.bool_)
    main = mode != 2
    for j in range(j0, n):
        st = stage if j == j0 else 0
        if st == 0 and main:
            propagate(c, nd, phi_dd[j], phi_dp[j], phi_p[j], q_dd[j],
                      markov_q(phi_p[j], var_p[j]))
            propagate(p_hat, nd_nav, ph_dd[j], ph_dp[j], ph_p[j], qh_dd[j],
                      markov_q(ph_p[j], var_h[j]))
        if st <= 1:
            q_p = markov_q(phi_p[j], var_p[j])
            for s in range(n_psi):
                for col in range(npar):
                    if pmask_psi[s, col] * q_p[col] != 0.0:
                        return 1, j, 0
            if kc > 0:
                psi_propagate(psi, nd, phi_dd[j], phi_dp[j], phi_p[j])
            if nf > 0:
                propagate_stack(cs, idx, na, pos, todo, nd, phi_dd[j], phi_dp[j], phi_p[j],
                                q_src[j], qsel, q_p, pmask, flags)
                for s in range(nf):
                    if flags[s]:
                        return 2, j, 0
            if reset[j]:
                return 3, j, 0
        e_first = e0 if st == 2 else lo[j]
        for e in range(e_first, hi[j]):
            m = rows[e]
            hn = np.ascontiguousarray(h_nav[e, :m])
            ha = np.ascontiguousarray(h_aug[e, :m])
            rf = np.ascontiguousarray(r_f[e, :m, :m])
            rt = np.ascontiguousarray(r_t[e, :m, :m])
            if main:
                k_hat = kalman_update_inplace(p_hat, hn, rf)
                if mode == 1:
                    k_log[e, :, :m] = k_hat
            else:
                k_hat = np.ascontiguousarray(k_log[e, :, :m])
            k_aug = np.zeros((n_aug, m))      # L = [0; K_hat], Joseph gain -L
            for i in range(nav_in_struct.size):
                for a in range(m):
                    k_aug[nav_in_struct[i], a] = -k_hat[i, a]
            if main:
                joseph_update_inplace(c, k_aug, ha, rt)
            if kc > 0:
                psi_update(psi, k_aug, ha)
            if nf > 0:
                for s in range(nf):
                    r_on[s] = sensors[s, sensor[e]]
                joseph_stack(cs, idx, na, pos, todo, k_aug, ha, rt, r_on, flags)
                for s in range(nf):
                    if flags[s]:
                        k_out[:, :] = 0.0
                        k_out[:, :m] = k_aug
                        return 4, j, e
        i = slot[j]
        if i >= 0 and main:
            nav_err[i] = select_sparse(c, se_ptr, se_ind, se_val)
            disp[i] = select_sparse(c, sd_ptr, sd_ind, sd_val)
            onb[i] = select_sparse(p_hat, so_ptr, so_ind, so_val)
            if check:
                cons[i] = _consistency(c, p_hat, me_ptr, me_ind, me_val)
        if i >= 0:
            if nf > 0:
                x = select_stack(cs, pos, se_cols, se_sel)
                y = select_stack(cs, pos, sd_cols, sd_sel)
                for s in range(nf):
                    bud[full_order[s], i] = x[s]
                    bud_d[full_order[s], i] = y[s]
            if n_psi > 0 and kc > 0:
                x = select_blocks(psi, se_cols, se_sel, psi_c0, psi_ranges)
                y = select_blocks(psi, sd_cols, sd_sel, psi_c0, psi_ranges)
                for g in range(n_psi):
                    bud[psi_order[g], i] = x[g]
                    bud_d[psi_order[g], i] = y[g]
    return 0, n, 0


@njit(cache=True)
def _consistency(c, p_hat, ptr, ind, val):
    """Largest ``|E - P_hat| / sqrt(P_hat_ii P_hat_jj)`` over the defined entries, with
    ``E = M C M^T`` the true navigation-error covariance (0 when none is defined)."""
    e = select_sparse(c, ptr, ind, val)
    n = p_hat.shape[0]
    worst = 0.0
    for i in range(n):
        for j in range(n):
            d = math.sqrt(max(p_hat[i, i] * p_hat[j, j], 0.0))
            if d > 0.0:
                x = abs(e[i, j] - p_hat[i, j]) / d
                if x > worst:
                    worst = x
    return worst
