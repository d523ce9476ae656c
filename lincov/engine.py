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

Cost (high baseline: 2108 steps, 2289 updates): one Taylor pass per step discretizes the
model and every noise group at once (:func:`lunarnav.discretize.discretize_multi`), block
by block of the dynamics (the 27 dynamic states fall into 5 to 10 independent blocks, the
largest 6 to 21 states); the propagation skips the zeros of the block-diagonal transition
and the updates only touch the rows of the gain and the columns of ``H_aug``
(:func:`lunarnav.covariance.propagate`, :func:`lunarnav.covariance.joseph_update_inplace`).
The models, discretizations and measurements of 256 intervals at a time are computed in
batches (:meth:`lincov.model.LinearModel.steps`, :func:`discretize_intervals`,
``measurement_stack``), the next chunk's on a second thread while this one propagates
(:func:`overlap`; a budget's sources on a third, a chunk behind, with the run's gains), and
their propagations, updates and outputs run in one compiled loop
(:func:`_run_intervals`) that calls the same kernels; it hands back to Python only for
resets and for the rare changes of a budget's representation. No two intervals of a run
share their model (the nominal moves, coast included: no block repeats bit for bit from
one step to the next but the trivial ones), so nothing is reused within a run; a
:class:`Reuse` shares them across runs, and a :class:`Trial` runs in the same compiled
loop. In a budget, sources of random
constants only are carried as sensitivity matrices and the others as covariances on the
states they can reach (:class:`_Budget`); results equal a dense textbook loop to
round-off (``tests/test_lincov_fast.py`` keeps one as the reference).

The loop (:func:`propagate_covariances`) has the hooks of the studies built on it: a
start state and a stop tick, a :class:`Reuse` of discretized intervals and
measurements across runs, a :class:`Trial` of other accuracies and a callback before
each update (which alone, with ``on_tick``, sends the loop to Python, one interval at a
time).

Modules: this one holds the run (:func:`run_lincov`, :func:`prepare`) and its result;
:mod:`lincov.loop` the loop and its pieces; :mod:`lincov.budget` the error budget.
"""

import time
from dataclasses import dataclass, field

import numpy as np

from flight_sw.schedule import build_schedule
from lincov.budget import reset_state, source_masks
from lincov.export import to_dataset
from lincov.loop import Reuse, Trial, initial_state, propagate_covariances
from lincov.model import LinearModel
from lunarnav.sources import GROUPS, SOURCES
from trajectory.design import build_nominal

#: The engine's API: the run, its pieces for the studies built on it (:mod:`lincov.loop`,
#: :mod:`lincov.budget`) and the budget's sources (:mod:`lunarnav.sources`).
__all__ = ["run_lincov", "prepare", "load_kernels", "LinCovResult", "event_ticks",
           "propagate_covariances", "initial_state", "Reuse", "Trial", "source_masks",
           "reset_state", "SOURCES", "GROUPS"]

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
    #: per-update innovation covariances when asked for (validation.residuals.InnovationRecorder)
    innovations: object = None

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

    def to_xarray(self, dispersion_budget=False):
        """The covariance histories as an xarray Dataset (:func:`lincov.export.to_dataset`)."""

        return to_dataset(self, dispersion_budget)

    def event_values(self, what="nav_error", block="r"):
        """3-sigma RSS at PDI, end of braking and landing."""
        v = self.rss3(what, block)
        ev = self.nominal.events
        return {k: float(v[self.index_at(ev[e])]) for k, e in
                (("pdi", "pdi"), ("braking_end", "braking_end"), ("landing", "landing"))}

def event_ticks(schedule, max_step_coast, max_step_powered, extra=()):
    """Propagation grid: every measurement, output, mode change and reset tick, subdivided so
    that no interval exceeds the phase's longest step."""
    step = schedule.step
    n = schedule.n_ticks
    mode = schedule.accel_on.astype(int) * 2 + schedule.thrusting.astype(int)
    changes = np.nonzero(np.diff(mode))[0] + 1
    base = np.unique(np.concatenate([[0, n], schedule.meas_tick, schedule.output_ticks, changes,
                                     [x for x in extra if 0 < x <= n]]).astype(np.int64))
    a, b = base[:-1], base[1:]
    mx = np.where(schedule.thrusting[np.minimum(a, n - 1)], max_step_powered, max_step_coast)
    k = np.maximum(1, np.ceil((b - a) * step / mx - 1e-9).astype(np.int64))
    ticks = [np.zeros(1, dtype=np.int64), b[k == 1]]        # one interval: its end
    for aa, bb, kk in zip(a[k > 1], b[k > 1], k[k > 1]):
        ticks.append(np.round(np.linspace(aa, bb, kk + 1)).astype(np.int64)[1:])
    return np.unique(np.concatenate(ticks))

def prepare(scenario, nominal=None, max_step_coast=2.0, max_step_powered=1.0):
    """Build (nominal, schedule, model, ticks) for a scenario."""
    if nominal is None:
        nominal = build_nominal(scenario)
    sched = build_schedule(scenario, nominal)
    model = LinearModel(scenario, nominal, sched)
    ticks = event_ticks(sched, max_step_coast, max_step_powered,
                        extra=tuple(model.resets) + model.tier_ticks)
    model.precompute(np.concatenate([0.5 * (ticks[1:] + ticks[:-1]) * sched.step,
                                     ticks * sched.step, [nominal.t[0]]]))
    return nominal, sched, model, ticks


def load_kernels(scenario, nominal=None):
    """Load (or compile) every compiled kernel of a run of ``scenario``, so that the
    runtime of a run that follows is the engine's own.

    Runs the loop over the first intervals, with and without the full budget, and
    linearizes the first measurement of each sensor of the schedule.
    """
    nominal, sched, model, ticks = prepare(scenario, nominal)
    stop = int(ticks[min(ticks.size - 1, 3)])
    for masks in ({}, source_masks(model, tuple(SOURCES))):
        propagate_covariances(model, sched, ticks, masks, stop_tick=stop)
    codes, first = np.unique(sched.meas_sensor, return_index=True)
    if codes.size:
        model.measurement_stack(sched.meas_tick[first], codes)


def run_lincov(scenario, *, nominal=None, budget=None, max_step_coast=2.0, max_step_powered=1.0,
               check_consistency=False):
    """Run LinCov on ``scenario`` from deorbit to landing.

    Parameters
    ----------
    scenario : lunarnav.scenario.Scenario
    nominal : NominalTrajectory, optional (built with trajectory.design.build_nominal)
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
