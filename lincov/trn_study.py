"""Terrain-relative navigation requirements (paper Section VI, Tables 7-8, Figs. 9-12, A1-A10).

For each trajectory x TRN type (position, angles) x operating region (I-V) x schedule
(one measurement at the region start, every 30 s, every 10 s), find the TRN instrument
accuracy ``sigma`` (``sigma_pos`` in m, ``sigma_ang`` in rad; Table 7 error models) for
which the LinCov relative navigation position error at landing (lander relative to the
landing site, :meth:`lincov.engine.LinCovResult.rss3` ``("nav_error", "rel")``) is exactly
the requirement, 100 m 3-sigma. The filter is re-designed for every trial: its TRN bias
and noise sigmas equal the trial's (the scenario's filter copy follows the truth).

Method
------
* The TRN parameter states couple to nothing before the first TRN measurement, so the
  augmented covariance ``C``, the onboard ``P_hat`` and the budget covariances at a
  region's start do not depend on the trial sigma except through the TRN parameter
  blocks, which sit at their steady-state variances, uncorrelated. One LinCov pass per
  trajectory (TRN off, from deorbit) is stopped at every region start; each trial copies
  that state, overwrites the TRN blocks with the trial's steady-state variances and
  continues to landing. The result equals a full run of the cell's scenario with
  :func:`lincov.engine.run_lincov` (tested to 1e-9).
* The passes are runs of the engine's loop :func:`lincov.engine.propagate_covariances`
  (the budget groups are its budget sources). The discretized intervals and the
  measurement partials do not depend on sigma: one :class:`lincov.engine.Reuse` per
  trajectory computes each once for every cell and trial; a trial
  (:class:`lincov.engine.Trial`) only redoes the covariance arithmetic with its own TRN
  Markov variances and TRN noise covariances.
* Landing error ``L(sigma)`` increases with sigma. ``L`` of a perfect instrument (sigma
  -> 0; a zero noise is singular, so sigma = :data:`PERFECT_FRACTION` times the
  scenario's working value is used) decides feasibility. Otherwise the root of
  ``y(sigma) = ln((L^2 - L0^2) / (req^2 - L0^2))`` is found in ``x = ln sigma``: ``y`` is
  close to linear with slope 2 (a contribution proportional to sigma, the paper's
  linear extrapolation of the budget), so the first guess is the paper's extrapolation
  and the next steps are secant steps kept inside the bracket (false position, then
  bisection, when a step would leave it), stopped when the sigma is
  converged to ``rtol`` (0.5 %) and ``L`` is within ``rtol`` of the requirement.

Public API::

    Cell(trajectory, type, region, schedule)
    TrajectoryStudy(scenario, regions=REGIONS, budget=True)
        .landing_error(type, region, schedule, sigma) -> m, 3-sigma
        .solve(type, region, schedule, requirement_m=100, rtol=0.005) -> CellResult
        .budget(result) -> pandas.DataFrame (relative-error budget against altitude)
        .scenario_for(type, region, schedule, sigma) -> Scenario
    run_study(trajectories, types, regions, schedules, ...) -> StudyResult
    cell_scenario(cell_or_result, sigma=None) -> Scenario
    write_outputs(study, out_dir) -> [paths]
    add_parser(study_subparsers); run(args)     # ``lunarnav study trn-requirements``

The cells, their results and scenarios are defined in :mod:`lincov.trn_cells`, the
reports in :mod:`lincov.trn_outputs`; this module re-exports their public names.
"""

import dataclasses
import math
import time
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from flight_sw.schedule import TRN_ANGLES, TRN_POSITION, build_schedule
from lincov.engine import (SOURCES, Reuse, Trial, event_ticks, initial_state, propagate_covariances,
                           reset_state, source_masks)
from lincov.model import ND_N, ND_T, LinearModel
from lincov.parallel import map_ordered, resolve_workers
from lincov.trn_cells import (BUDGET_GROUPS, PERFECT_FRACTION, REGIONS, REQUIREMENT_M, RTOL,
                              SCHEDULE_LABELS, SCHEDULES, SENSOR_NAMES, SIGMA_UNITS, TRAJECTORIES,
                              TRN_TYPES, Cell, CellResult, TrnStudyError, base_scenario,
                              cell_scenario, check_choice, check_sigma, trn_overrides,
                              working_sigma)
from lincov.trn_outputs import grid_markdown, plot_budget, plot_grids, write_outputs
from lunarnav.constants import RHO_MOON
from lunarnav.states import PARAM_GROUPS, TRUTH, param_offset
from trajectory.design import build_nominal

_CODE = {"position": TRN_POSITION, "angles": TRN_ANGLES}
_PARAMS = {"position": PARAM_GROUPS["trnpos"], "angles": PARAM_GROUPS["trnang"]}
_MAX_EVALS = 40


# ===================================================================== group masks


def group_masks(model, groups=None):
    """Engine budget masks (:func:`lincov.engine.source_masks`) merged per group.

    A group's initial covariance, Markov noise, noise inputs, measurement noises and
    resets are the union of its sources' (the sources own disjoint states), so each
    group's contribution is the sum of its sources' contributions.
    """
    groups = BUDGET_GROUPS if groups is None else groups
    per = source_masks(model, tuple(SOURCES))
    out = {}
    for g, names in groups.items():
        ms = [per[n] for n in names]
        out[g] = dict(c0=sum(m["c0"] for m in ms),
                      markov=np.maximum.reduce([m["markov"] for m in ms]),
                      cols=np.unique(np.concatenate([m["cols"] for m in ms])).astype(int),
                      sensors=tuple(sorted({s for m in ms for s in m["sensors"]})),
                      resets=tuple(sorted({r for m in ms for r in m["resets"]})))
    return out


# ===================================================================== one trajectory


@dataclass
class _CellPlan:
    """Sigma-independent data of one cell: schedule, grid, start tick."""

    schedule: object
    grid: np.ndarray              # full propagation grid of the cell (engine event_ticks)
    t0: int                       # tick of the shared state the tail starts from
    first_trn_tick: int


class TrajectoryStudy:
    """The TRN requirement study on one trajectory (one base scenario).

    Parameters
    ----------
    scenario : Scenario or shipped name; its TRN sensors and region are ignored (each cell
        sets its own)
    regions : regions whose start states are kept (the shared pass stops at each)
    budget : also propagate the budget groups of :data:`BUDGET_GROUPS` (needed by
        :meth:`budget`)
    nominal : optional NominalTrajectory
    max_step_coast, max_step_powered : longest propagation interval (s), as the engine
    """

    def __init__(self, scenario, regions=REGIONS, budget=True, nominal=None,
                 max_step_coast=2.0, max_step_powered=1.0):
        t_start = time.perf_counter()
        base = base_scenario(scenario)
        regions = tuple(regions)
        for r in regions:
            check_choice("region", r, REGIONS)
        if not regions:
            raise TrnStudyError("regions: at least one region is needed")
        self.base = base
        self.name = base.name
        self.regions = regions
        self.max_step = (float(max_step_coast), float(max_step_powered))
        self.prefix_scenario = base.with_overrides({
            "sensors.trn_position.enabled": False, "sensors.trn_angles.enabled": False,
            "trn.region": "none"})
        if nominal is None:
            nominal = build_nominal(base)
        self.nominal = nominal
        self.schedule = build_schedule(self.prefix_scenario, nominal)
        self.model = LinearModel(self.prefix_scenario, nominal, self.schedule)
        self.grid = event_ticks(self.schedule, *self.max_step,
                                extra=tuple(self.model.resets) + self.model.tier_ticks)
        self.working_sigma = {t: working_sigma(base, t) for t in TRN_TYPES}
        self._check_filter_follows()
        # plans of every cell (sigma-independent), then one nominal cache for all of them
        self._plans = {}
        self._grids = {}
        times = [self.grid]
        for reg in regions:
            for typ in TRN_TYPES:
                for sch in SCHEDULES:
                    p = self._make_plan(typ, reg, sch)
                    self._plans[(typ, reg, sch)] = p
                    times.append(p.grid[p.grid >= p.t0])
        allt = np.unique(np.concatenate(times))
        step = self.schedule.step
        self.model.precompute(np.concatenate([0.5 * (allt[1:] + allt[:-1]) * step, allt * step,
                                              [nominal.t[0]]]))
        self._reuse = Reuse()
        self._prefix(budget)
        self.setup_s = time.perf_counter() - t_start

    # ------------------------------------------------------------ setup
    def _check_filter_follows(self):
        """The study re-designs the filter per trial: its TRN sigmas must follow the truth."""
        for typ in TRN_TYPES:
            sc = self.scenario_for(typ, self.regions[0], "10s", 2.0 * self.working_sigma[typ])
            sig_t, _ = sc.param_sigma_tau("truth")
            sig_f, _ = sc.param_sigma_tau("filter")
            idx = self._param_index(typ)
            r_t = sc.measurement_noise(SENSOR_NAMES[typ], "truth")
            r_f = sc.measurement_noise(SENSOR_NAMES[typ], "filter")
            scale = math.sqrt(getattr(sc.filter.noise_scale, SENSOR_NAMES[typ]))
            if not (np.allclose(sig_t[idx], sig_f[idx], rtol=1e-12, atol=0.0)
                    and np.allclose(r_t * scale, r_f, rtol=1e-12, atol=0.0)):
                raise TrnStudyError(
                    f"{self.name}: the filter's {SENSOR_NAMES[typ]} accuracy does not follow the "
                    "truth (filter.overrides or source switches fix it); the requirement "
                    "study re-designs the filter for every trial accuracy")

    @staticmethod
    def _param_index(type_):
        """Indices of the TRN type's parameter states within the 63 parameters."""
        out = []
        for blk in _PARAMS[type_]:
            k = param_offset(blk)
            n = TRUTH[blk].stop - TRUTH[blk].start
            out.extend(range(k, k + n))
        return np.array(out, dtype=int)

    def _cell_schedule(self, scenario, type_):
        """The cell's schedule: the shared one plus its TRN events (as build_schedule)."""
        sched = self.schedule
        step = sched.step
        cfg = getattr(scenario.sensors, SENSOR_NAMES[type_])
        rel = scenario.trn.measurement_times(rate=cfg.rate)
        t_pdi = float(self.nominal.events["pdi"])
        t = np.array([int(round(float(t_pdi + x) / step)) for x in rel], dtype=np.int64)
        t = t[(t >= 1) & (t <= sched.n_ticks)]
        tick = np.concatenate([sched.meas_tick, t])
        code = np.concatenate([sched.meas_sensor, np.full(t.size, _CODE[type_])]).astype(np.int64)
        order = np.lexsort((code, tick))
        return dataclasses.replace(sched, meas_tick=tick[order], meas_sensor=code[order])

    def _make_plan(self, type_, region, schedule):
        sc = self.scenario_for(type_, region, schedule, self.working_sigma[type_])
        sched = self._cell_schedule(sc, type_)
        trn = sched.meas_tick[sched.meas_sensor == _CODE[type_]]
        gkey = tuple(int(x) for x in trn)
        grid = self._grids.get(gkey)
        if grid is None:
            grid = event_ticks(sched, *self.max_step,
                                extra=tuple(self.model.resets) + self.model.tier_ticks)
            self._grids[gkey] = grid
        if trn.size == 0:
            raise TrnStudyError(f"{self.name} {type_} region {region} schedule {schedule}: no "
                                "TRN measurement falls between deorbit and landing")
        first = int(trn[0])
        gb = self.grid[self.grid < first]
        gc = grid[grid < first]
        n = min(gb.size, gc.size)
        diff = np.nonzero(gb[:n] != gc[:n])[0]
        k = int(diff[0]) if diff.size else n
        if k == 0:
            raise TrnStudyError(f"{self.name}: region {region} starts at deorbit; nothing to share")
        return _CellPlan(schedule=sched, grid=grid, t0=int(gb[k - 1]), first_trn_tick=first)

    def _prefix(self, budget):
        """One shared pass (TRN off) from deorbit, stopped at every cell's start tick.

        Keeps the state at each stop and, with the budget groups, the relative navigation
        error (total and per group) at the output ticks (:func:`_rel_rows`).
        """
        self.masks = group_masks(self.model) if budget else {}
        self._states = {}
        state = initial_state(self.model, self.masks)
        ticks, rows = [np.zeros(1, dtype=np.int64)], [_rel_rows_of_state(self, state)]
        for t0 in sorted({p.t0 for p in self._plans.values()}):
            if not np.any(self.grid == t0):
                raise RuntimeError(f"shared pass: tick {t0} is not on the propagation grid")
            out = propagate_covariances(self.model, self.schedule, self.grid, self.masks,
                                        start=state, stop_tick=t0)
            new = out["ticks"] > state[0]          # the start tick is already recorded
            ticks.append(out["ticks"][new])
            rows.append(_rel_rows(out)[new])
            state = self._states[t0] = out["state"]
        self._prefix_hist = (np.concatenate(ticks), np.concatenate(rows))

    # ------------------------------------------------------------ scenarios
    def scenario_for(self, type_, region, schedule, sigma):
        """The cell's scenario at accuracy ``sigma`` (SI), from this study's base."""
        check_choice("type", type_, TRN_TYPES)
        check_choice("region", region, REGIONS)
        check_choice("schedule", schedule, SCHEDULES)
        s = check_sigma(sigma)
        return self.base.with_overrides(trn_overrides(type_, region, schedule, s))

    def plan(self, type_, region, schedule):
        check_choice("type", type_, TRN_TYPES)
        check_choice("region", region, REGIONS)
        check_choice("schedule", schedule, SCHEDULES)
        key = (type_, region, schedule)
        if key not in self._plans:
            raise TrnStudyError(f"region {region} was not prepared by this study (regions: "
                                f"{', '.join(self.regions)})")
        return self._plans[key]

    # ------------------------------------------------------------ one trial
    def _trial(self, sc, type_):
        """The engine :class:`lincov.engine.Trial` of a cell's scenario: TRN Markov
        variances (truth, filter) and TRN noise covariances."""
        idx = self._param_index(type_)
        sig_t, _ = sc.param_sigma_tau("truth")
        sig_f, _ = sc.param_sigma_tau("filter")
        name = SENSOR_NAMES[type_]
        return Trial(sensor=_CODE[type_], markov=idx, var_truth=sig_t[idx] ** 2,
                     var_filter=sig_f[idx] ** 2,
                     r_truth=np.diag(sc.measurement_noise(name, "truth") ** 2),
                     r_filter=np.diag(sc.measurement_noise(name, "filter") ** 2))

    def _start_state(self, plan, type_, var_t, var_f, masks=None):
        """Copy of the shared state at the cell's start with the trial's TRN blocks."""
        tick, c, p_hat, c_src = self._states[plan.t0]
        c = c.copy()
        p_hat = p_hat.copy()
        idx = self._param_index(type_)
        t_struct = self.model.truth_in_struct[ND_T + idx]
        n_struct = self.model.nav_in_struct[ND_N + idx]
        n_index = ND_N + idx
        reset_state(c, t_struct, None)
        c[t_struct, t_struct] = var_t
        reset_state(c, n_struct, None)
        reset_state(p_hat, n_index, None)
        p_hat[n_index, n_index] = var_f
        src = {}
        if masks:
            for g, cs in c_src.items():
                cs = cs.copy()
                reset_state(cs, t_struct, None)
                reset_state(cs, n_struct, None)
                if masks[g]["markov"][idx].any():
                    cs[t_struct, t_struct] = var_t
                src[g] = cs
        return (tick, c, p_hat, src)

    def landing_error(self, type_, region, schedule, sigma):
        """LinCov relative navigation position error at landing (m, 3-sigma) at ``sigma``.

        ``sigma``: m (position TRN) or rad (angles TRN), > 0. The truth and the filter
        carry the same TRN accuracy (the filter is re-designed for the trial).
        """
        c = self._continue(type_, region, schedule, sigma)["state"][1]
        rel = self.model.sel_err[9:12]
        return float(3.0 * math.sqrt(max(float(np.trace(rel @ c @ rel.T)), 0.0)))

    def los_uncertainty(self, type_, region, schedule, sigma):
        """Prior line-of-sight uncertainty of each angles fix of a cell at accuracy ``sigma``.

        For each update of the cell's angles TRN: ``(t s, phi rad)`` with ``phi`` the
        square root of the largest eigenvalue of ``H C H^T``, the covariance of the
        measured angles that the true navigation error ``C`` produces before the fix. The
        linear theory needs ``phi`` small: the measurement's second-order terms grow as
        ``phi^2`` (compare with ``sigma``). A diagnostic: no threshold on it separated the
        Monte Carlo checks of docs/trn_study.md. Position TRN (linear in position): [].
        """
        if type_ != "angles":
            return []
        out = []

        def probe(tick, mm, c, *_):
            if mm.sensor == TRN_ANGLES:
                h = mm.h_aug
                out.append((tick * self.schedule.step,
                            float(np.sqrt(max(np.linalg.eigvalsh(h @ c @ h.T)[-1], 0.0)))))

        self._continue(type_, region, schedule, sigma, on_fix=probe)
        return out

    def _continue(self, type_, region, schedule, sigma, masks=None, on_fix=None):
        """From the shared state at the cell's start to landing at accuracy ``sigma``.

        Returns the output of :func:`lincov.engine.propagate_covariances` (recorded at
        every output tick with ``masks``, at landing only without).
        """
        plan = self.plan(type_, region, schedule)
        trial = self._trial(self.scenario_for(type_, region, schedule, sigma), type_)
        start = self._start_state(plan, type_, trial.var_truth, trial.var_filter, masks=masks)
        out = propagate_covariances(self.model, plan.schedule, plan.grid, masks, start=start,
                                    reuse=self._reuse, trial=trial, on_update=on_fix,
                                    outputs=bool(masks))
        if out["state"][0] != self.schedule.n_ticks:
            raise RuntimeError("the continuation did not reach landing")
        out["start"] = start
        return out

    # ------------------------------------------------------------ root finding
    def solve(self, type_, region, schedule, requirement_m=REQUIREMENT_M, rtol=RTOL):
        """Required accuracy of one cell (see the module docstring for the method).

        Returns
        -------
        CellResult; ``feasible`` False ("cannot meet") when a perfect instrument leaves a
        landing error at or above ``requirement_m``.
        """
        t_start = time.perf_counter()
        self.plan(type_, region, schedule)
        req = float(requirement_m)
        if not math.isfinite(req) or req <= 0.0:
            raise TrnStudyError(f"requirement_m: expected a positive number of metres, got "
                                f"{requirement_m!r}")
        rtol = float(rtol)
        if not 0.0 < rtol < 0.5:
            raise TrnStudyError(f"rtol: expected a relative tolerance in (0, 0.5), got {rtol!r}")
        cell = Cell(self.name, type_, region, schedule)
        scale = self.working_sigma[type_]
        evals = []

        def f(sigma):
            val = self.landing_error(type_, region, schedule, sigma)
            evals.append((float(sigma), val))
            return val

        s0 = PERFECT_FRACTION * scale
        l0 = f(s0)

        def result(feasible, sigma, l_at):
            return CellResult(cell=cell, feasible=feasible, required_sigma=sigma,
                              landing_error_perfect_m=l0, landing_error_m=l_at,
                              sigma_perfect=s0, requirement_m=req, evaluations=tuple(evals),
                              runtime_s=time.perf_counter() - t_start)

        if l0 >= req:
            return result(False, None, l0)
        d_req = req * req - l0 * l0
        xtol = math.log1p(rtol)

        def y_of(val):
            d = val * val - l0 * l0
            return math.log(d / d_req) if d > 0.0 else -math.inf

        # first point: the working sigma, scaled until the TRN contribution is resolved
        x = math.log(scale)
        y = y_of(f(scale))
        while not math.isfinite(y) and len(evals) < _MAX_EVALS:
            x += math.log(1e3)
            y = y_of(f(math.exp(x)))
        lo = hi = None                       # (x, y) with y < 0, y > 0
        slope = 2.0                          # the paper's linear extrapolation
        prev = None
        while len(evals) < _MAX_EVALS:
            if y < 0.0:
                lo = (x, y)
            else:
                hi = (x, y)
            if prev is not None and x != prev[0] and math.isfinite(prev[1]):
                s = (y - prev[1]) / (x - prev[0])
                if s > 0.0 and math.isfinite(s):
                    slope = s
            step = -y / slope
            l_here = evals[-1][1]
            if (abs(l_here / req - 1.0) <= rtol and abs(step) <= 0.5 * xtol) or \
                    (lo is not None and hi is not None and hi[0] - lo[0] <= xtol
                     and abs(l_here / req - 1.0) <= rtol):
                return result(True, math.exp(x), l_here)
            x_new = x + step
            if lo is not None and hi is not None:
                if not (lo[0] < x_new < hi[0]):
                    # Illinois-style false position inside the bracket
                    x_new = lo[0] - lo[1] * (hi[0] - lo[0]) / (hi[1] - lo[1])
                    if not (lo[0] < x_new < hi[0]):
                        x_new = 0.5 * (lo[0] + hi[0])
            else:
                if hi is None and x > math.log(scale) + math.log(1e8):
                    return result(True, math.inf, l_here)   # met even without a useful TRN
                x_new = x + max(min(step, math.log(1e3)), -math.log(1e3))
            prev = (x, y)
            x = x_new
            y = y_of(f(math.exp(x)))
            if not math.isfinite(y):
                y = -1e3                      # below the resolution: certainly under
        raise RuntimeError(f"{cell}: the root finding did not converge in {_MAX_EVALS} "
                           f"evaluations: {evals}")

    # ------------------------------------------------------------ budgets
    def budget(self, result, t_from=None):
        """Relative-navigation error budget of a cell at its required accuracy (Figs. A1-A10).

        The gains are those of the cell at that accuracy; every group of
        :data:`BUDGET_GROUPS` propagates linearly from deorbit (shared pass, then the
        cell's continuation), so the group covariances add up to the total.

        Returns
        -------
        pandas.DataFrame: t (s from deorbit), altitude_m, range_m, trn_window (True from
        the first to the last TRN measurement), total (m, 3-sigma relative navigation
        position error), one column per group (m, 3-sigma), rss (of the groups). Rows from
        ``t_from`` (s from deorbit; default: the start of region V, 60 s before PDI) to
        landing. An infeasible result is budgeted with its perfect instrument.
        """

        if not self.masks:
            raise TrnStudyError("budget: this study was built with budget=False")
        if not isinstance(result, CellResult):
            raise TrnStudyError("budget: pass a CellResult (with its required sigma)")
        cell = result.cell
        if cell.trajectory != self.name:
            raise TrnStudyError(f"budget: {cell} is not a cell of the {self.name} study")
        sigma = result.required_sigma if result.feasible else result.sigma_perfect
        if not math.isfinite(sigma):
            raise TrnStudyError(f"budget: {cell} has no finite required accuracy")
        plan = self.plan(cell.type, cell.region, cell.schedule)
        tail = self._continue(cell.type, cell.region, cell.schedule, sigma, masks=self.masks)
        pre_ticks, pre_rows = self._prefix_hist
        before = pre_ticks < plan.t0
        after = tail["ticks"] > plan.t0
        ticks = np.concatenate([pre_ticks[before], [plan.t0], tail["ticks"][after]])
        rows = np.concatenate([pre_rows[before], _rel_rows_of_state(self, tail["start"]),
                               _rel_rows(tail)[after]])
        if np.any(np.diff(ticks) <= 0):
            raise RuntimeError("budget history is not in time order")
        step = self.schedule.step
        t = ticks * step
        if t_from is None:
            t_from = float(self.nominal.events["pdi"]) + self.base.trn.window("V")[0]
        sel = t >= t_from - 1e-9
        st = self.nominal.state_at(t[sel])
        alt = np.linalg.norm(st.r_i, axis=1) - RHO_MOON
        c_ = np.linalg.norm(np.cross(st.r_i, st.r_site_i), axis=1)
        d_ = np.sum(st.r_i * st.r_site_i, axis=1)
        rng = RHO_MOON * np.arctan2(c_, d_)
        trn_t = plan.schedule.meas_tick[plan.schedule.meas_sensor == _CODE[cell.type]] * step
        w_end = float(self.nominal.events["pdi"]) + self.base.trn.window(cell.region)[1]
        t_end = max(trn_t[-1], min(w_end, t[-1]))
        frame = {"t": t[sel], "altitude_m": alt, "range_m": rng,
                 "trn_window": (t[sel] >= trn_t[0] - 1e-9) & (t[sel] <= t_end + 1e-9)}
        frame["total"] = rows[sel, 0]
        for k, g in enumerate(self.masks):
            frame[g] = rows[sel, 1 + k]
        frame["rss"] = np.sqrt(sum(frame[g] ** 2 for g in self.masks))
        return pd.DataFrame(frame)


def _rel_rows(out):
    """(n_out, 1 + n_groups) 3-sigma relative navigation position error (m) at the output
    ticks of an engine run: total, then one column per budget group."""
    covs = [out["nav_error"]] + list(out["budget"].values())
    return np.stack([3.0 * np.sqrt(np.maximum(np.trace(c[:, 9:12, 9:12], axis1=1, axis2=2),
                                              0.0)) for c in covs], axis=1)


def _rel_rows_of_state(study, state):
    """(1, 1 + n_groups) :func:`_rel_rows` of a loop state ``(tick, c, p_hat, c_src)``."""
    rel = study.model.sel_err[9:12]
    covs = [state[1]] + [state[3][g] for g in study.masks]
    return np.array([[3.0 * math.sqrt(max(float(np.trace(rel @ c @ rel.T)), 0.0))
                      for c in covs]])


# ===================================================================== the study


@dataclass
class StudyResult:
    """All cells of a study, with the budgets of the feasible every-10-s cells."""

    results: list
    requirement_m: float
    budgets: dict = field(default_factory=dict)   # {(trajectory, type, region): DataFrame}
    wall_s: float = 0.0
    solve_s: float = 0.0
    setup_s: float = 0.0
    budget_s: float = 0.0

    def to_json(self):
        return {"cells": [r.to_json() for r in self.results]}

    def cell(self, trajectory, type_, region, schedule):
        for r in self.results:
            c = r.cell
            if (c.trajectory, c.type, c.region, c.schedule) == \
                    (trajectory, type_, region, schedule):
                return r
        raise KeyError((trajectory, type_, region, schedule))

    def grid(self, trajectory, type_, text=False):
        """pandas DataFrame, rows: schedule, columns: region; required sigma (SI) or NaN,
        or the grid's text (``text=True``: ``cannot meet (X m)`` for infeasible cells)."""

        rows = []
        regions = [r for r in REGIONS if any(x.cell.region == r for x in self.results)]
        schedules = [s for s in SCHEDULES if any(x.cell.schedule == s for x in self.results)]
        for sch in schedules:
            row = {"schedule": sch}
            for reg in regions:
                try:
                    res = self.cell(trajectory, type_, reg, sch)
                except KeyError:
                    row[reg] = "" if text else math.nan
                    continue
                if text:
                    row[reg] = res.label()
                else:
                    row[reg] = res.required_sigma if res.feasible else math.nan
            rows.append(row)
        return pd.DataFrame(rows)


def _solve_trajectory(name, types, regions, schedules, requirement_m, rtol, budgets,
                      progress=None):
    """Solve every cell of one trajectory (and the budgets of its feasible 10 s cells)."""
    t0 = time.perf_counter()
    ts = TrajectoryStudy(name, regions=regions, budget=budgets)
    setup = time.perf_counter() - t0
    out = []
    for typ in types:
        for reg in regions:
            for sch in schedules:
                res = ts.solve(typ, reg, sch, requirement_m=requirement_m, rtol=rtol)
                out.append(res)
                if progress is not None:
                    progress(res)
    solve = time.perf_counter() - t0 - setup
    t1 = time.perf_counter()
    bud = {}
    if budgets:
        for res in out:
            if res.feasible and res.cell.schedule == "10s":
                bud[(res.cell.trajectory, res.cell.type, res.cell.region)] = ts.budget(res)
    return out, bud, setup, solve, time.perf_counter() - t1


def _solve_packed(args):
    """:func:`_solve_trajectory` of one argument tuple (a task of :func:`map_ordered`)."""
    return _solve_trajectory(*args)


def _as_tuple(value, choices, what):
    vals = (value,) if isinstance(value, str) else tuple(value)
    if not vals:
        raise TrnStudyError(f"{what}: at least one value is needed")
    if choices is not None:
        for v in vals:
            check_choice(what, v, choices)
    return vals


def run_study(trajectories=TRAJECTORIES, types=TRN_TYPES, regions=REGIONS, schedules=SCHEDULES,
              requirement_m=REQUIREMENT_M, rtol=RTOL, budgets=True, workers=None, progress=None):
    """The TRN requirement study: every trajectory x type x region x schedule.

    Parameters
    ----------
    trajectories : scenario names (shipped ``high``, ``low`` or TOML paths)
    types, regions, schedules : subsets of :data:`TRN_TYPES`, :data:`REGIONS`, :data:`SCHEDULES`
    requirement_m : landing relative navigation error requirement (m, 3-sigma)
    rtol : relative convergence of the root finding
    budgets : compute the budgets of the feasible every-10-s cells
    workers : processes, one trajectory each (None: every local core, at most one per
        trajectory; 1 runs in this process); the results do not depend on it
        (:func:`lincov.parallel.map_ordered`)
    progress : optional callback ``f(CellResult)`` (called only when the study runs in this
        process: one trajectory, or ``workers=1``)

    Returns
    -------
    StudyResult
    """
    t_start = time.perf_counter()
    trajectories = _as_tuple(trajectories, None, "trajectories")
    types = _as_tuple(types, TRN_TYPES, "type")
    regions = _as_tuple(regions, REGIONS, "region")
    schedules = _as_tuple(schedules, SCHEDULES, "schedule")
    regions = tuple(r for r in REGIONS if r in regions)
    schedules = tuple(s for s in SCHEDULES if s in schedules)
    args = [(n, types, regions, schedules, requirement_m, rtol, budgets) for n in trajectories]
    if resolve_workers(workers, len(args)) == 1:
        parts = [_solve_trajectory(*a, progress=progress) for a in args]
    else:
        parts = map_ordered(_solve_packed, args, workers)
    results, bud = [], {}
    setup = solve = bsec = 0.0
    for res, b, s_, v_, w_ in parts:
        results.extend(res)
        bud.update(b)
        setup += s_
        solve += v_
        bsec += w_
    return StudyResult(results=results, requirement_m=float(requirement_m), budgets=bud,
                       wall_s=time.perf_counter() - t_start, solve_s=solve, setup_s=setup,
                       budget_s=bsec)


__all__ = ["REQUIREMENT_M", "TRAJECTORIES", "TRN_TYPES", "REGIONS", "SCHEDULES", "SIGMA_UNITS",
           "SCHEDULE_LABELS", "RTOL", "PERFECT_FRACTION", "BUDGET_GROUPS", "TrnStudyError", "Cell", "CellResult",
           "TrajectoryStudy", "StudyResult", "run_study", "cell_scenario", "group_masks",
           "write_outputs", "plot_grids", "plot_budget", "grid_markdown", "check_choice",
           "check_sigma"]
