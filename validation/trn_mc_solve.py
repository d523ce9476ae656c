"""The TRN accuracy that meets the landing requirement in the Monte Carlo, with its interval.

:mod:`lincov.trn_study` finds the TRN instrument accuracy ``sigma_lincov`` (m or rad) at
which LinCov's landing relative navigation error is the requirement (100 m 3-sigma). This
module finds the same accuracy in the Monte Carlo, ``sigma_mc``, and compares the two.

A campaign of N runs is flown at any accuracy ``sigma`` with common random numbers: the
same N run seeds at every sigma, so the landing errors of run k at two sigmas are paired
and the Monte Carlo response is smooth in sigma. The caller supplies that campaign as
``evaluate(sigma) -> ndarray (N, 3)``: the landing relative navigation error of each run,
m, LVLH (downrange, cross-track, altitude); a failed run is a row of NaN.

Landing error
    ``L = 3 sqrt(sum_c mean_k e[k, c]**2) = 3 sqrt(mean_k |e_k|**2)``: the component sigmas
    about zero, root-sum-square, times 3 (the harness's convention, as in
    :mod:`validation.trn_check`). ``L`` is taken to be nondecreasing in sigma.

Root finding (:func:`solve_requirement`)
    ``y(x) = ln L(e**x) - ln req`` in ``x = ln sigma``. The first trial is ``sigma_lincov``;
    the first step is a Newton step with the caller's ``slope`` (``d ln L / d ln sigma``,
    LinCov's if known), the next ones secant steps through the two trials nearest the
    requirement, each at most a factor of 4 in sigma. Once two trials bracket the
    requirement the steps stay inside the bracket: the secant step when it falls inside,
    false position otherwise, bisection when the bracket has not halved in two bracketed
    steps. The search stops when ``|L / req - 1| <= rtol`` (converged) or after
    ``max_trials`` trials (not converged; the interpolated root is still returned).

Search limits
    The trials stay within a factor of :data:`SEARCH_FACTOR` (1e4) of ``sigma_lincov``. A
    trial at ``sigma_lincov / 1e4`` with ``L`` still above the requirement gives
    ``"cannot meet"``; a trial at ``sigma_lincov * 1e4`` still below gives
    ``"any accuracy"``. ``max_trials`` caps the root-finding trials; when they end with
    every trial on one side of the requirement and the extrapolated root (or a
    non-increasing response) points beyond the limit, one more trial, at the limit,
    decides. A solve therefore evaluates at most ``max_trials + 1`` sigmas.

Failed runs
    Runs are paired: a run with a non-finite entry at any trial is left out of every trial
    (``runs_failed``); at least :data:`MIN_RUNS` runs must remain.

Point estimate and interval
    ``sigma_mc`` is the root of the piecewise-linear interpolation of ``ln L`` against
    ``ln sigma`` through the trials (sorted by sigma), on the segment of two trials that
    bracket the requirement (the bracketing segment nearest the requirement if several;
    the end segment nearest the requirement, extrapolated, if none). The interval is a
    paired bootstrap over runs (:func:`bootstrap_root_interval`): every resample of the run
    indices is applied to every trial, its ``L`` at each trial gives its root by the same
    interpolation, and the equal-tailed percentile interval of the roots is the
    ``confidence`` interval of ``sigma_mc``. The same resamples give the interval of ``L``
    at ``sigma_lincov``.

Verdict
    From the first trial (the Monte Carlo at LinCov's accuracy) and the interval of
    ``L(sigma_lincov) / req`` against the band ``1 +- tol``, the rule of ``trn-check``
    written on one interval: ``"LinCov holds"`` when the interval lies inside the band,
    ``"LinCov optimistic"`` when it lies above it (the Monte Carlo error larger),
    ``"LinCov conservative"`` when below, ``"inconclusive"`` otherwise. ``trn-check``'s
    two one-sided tests at level ``alpha`` read the ``1 - 2 alpha`` interval; pass
    ``confidence=0.90`` for the same level as its default ``alpha = 0.05``.

Public API::

    landing_3sigma(e) -> float, m
    Trial(sigma, errors, landing_3sigma_m)
    McSolution(...).to_json() -> dict
    solve_requirement(evaluate, sigma_lincov, requirement_m=100.0, ...) -> McSolution
    bootstrap_root_interval(trials, requirement_m, confidence=0.95, ...) -> (low, high)
"""

import math
from dataclasses import dataclass

import numpy as np

from lunarnav.errors import InputError

__all__ = [
    "McSolution",
    "Trial",
    "bootstrap_root_interval",
    "landing_3sigma",
    "solve_requirement",
]

#: The search stays within this factor of ``sigma_lincov`` both ways.
SEARCH_FACTOR = 1.0e4
#: Largest factor in sigma of one open (unbracketed) step.
STEP_FACTOR = 4.0
#: Fewest runs, finite at every trial, that a solve or an interval accepts.
MIN_RUNS = 10
#: Status of a solution.
STATUSES = ("solved", "cannot meet", "any accuracy")
#: Verdict on LinCov's accuracy, from the Monte Carlo at ``sigma_lincov``.
VERDICTS = ("LinCov holds", "LinCov optimistic", "LinCov conservative", "inconclusive")

_LN_SEARCH = math.log(SEARCH_FACTOR)
_LN_STEP = math.log(STEP_FACTOR)
_X_EPS = 1e-9  # ln sigma: two trials closer than this are the same sigma
#: Resample block size, in run-index cells: a block's counts stay cache-sized (256 kB)
#: and its product with the per-run squared norms small enough for one BLAS thread.
_BLOCK_CELLS = 2**15


# ----------------------------------------------------------------------------- checks
def _number(name, value):
    try:
        return float(value)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be a number, got {value!r}") from None


def _positive(name, value, unit=""):
    v = _number(name, value)
    if not (math.isfinite(v) and v > 0.0):
        raise InputError(f"{name} must be finite and > 0{unit}, got {value!r}")
    return v


def _inside(name, value, lo, hi):
    v = _number(name, value)
    if not lo < v < hi:
        raise InputError(f"{name} must lie in ({lo:g}, {hi:g}), got {value!r}")
    return v


def _count(name, value, least):
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < least:
        raise InputError(f"{name} must be an integer >= {least}, got {value!r}")
    return int(value)


def _seed(seed):
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise InputError(f"seed must be a non-negative integer, got {seed!r}")
    return int(seed)


def _check_errors(e, name):
    """``e`` as a float array of shape (N, 3), N >= 1 (NaN allowed)."""
    try:
        e = np.array(e, dtype=float)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be a numeric array of shape (N, 3) (landing error, m, "
                         f"LVLH), got {type(e).__name__}") from None
    if e.ndim != 2 or e.shape[1] != 3 or e.shape[0] < 1:
        raise InputError(f"{name} must have shape (N, 3) (N runs, landing error in LVLH, m), "
                         f"got shape {e.shape}")
    return e


def _used_runs(errors, what):
    """Mask of the runs finite at every trial; InputError if fewer than MIN_RUNS."""
    used = np.ones(errors[0].shape[0], dtype=bool)
    for e in errors:
        used &= np.isfinite(e).all(axis=1)
    n = int(used.sum())
    if n < MIN_RUNS:
        raise InputError(f"{what}: only {n} of {used.size} runs are finite at every trial "
                         f"(a run failed at one trial is left out of all); at least "
                         f"{MIN_RUNS} are needed")
    return used


# ------------------------------------------------------------------------- statistics
def landing_3sigma(e):
    """Monte Carlo 3-sigma landing error: ``3 sqrt(sum_c mean_k e[k, c]**2)``.

    Parameters
    ----------
    e : array_like, shape (N, 3)
        Landing relative navigation error of N runs, m, LVLH (downrange, cross-track,
        altitude). Every entry finite: drop failed runs first.

    Returns
    -------
    float
        The component sigmas about zero, root-sum-square, times 3, m.

    Raises
    ------
    InputError
        If ``e`` is not shaped (N, 3) or holds a non-finite entry.
    """
    e = _check_errors(e, "e")
    bad = int(np.count_nonzero(~np.isfinite(e).all(axis=1)))
    if bad:
        raise InputError(f"e holds {bad} runs with non-finite entries (failed runs); "
                         "leave them out before computing the 3-sigma landing error")
    return float(3.0 * math.sqrt(float(np.mean(np.einsum("kc,kc->k", e, e)))))


def _squared_norms(errors, used):
    """Per-run squared norms ``|e_k|^2`` of the used runs, shape (n_used, T)."""
    return np.stack([np.einsum("kc,kc->k", e[used], e[used]) for e in errors], axis=1)


def _resample_blocks(n, bootstrap, seed):
    """The bootstrap's run indices, in blocks of whole resamples.

    Yields arrays of shape (b, n) of indices in ``[0, n)``, drawn in order from
    ``numpy.random.default_rng(seed)``; the block size depends only on ``n`` and
    ``bootstrap``, so the resamples depend only on ``(n, bootstrap, seed)``.
    """
    rng = np.random.default_rng(seed)
    block = max(1, min(bootstrap, _BLOCK_CELLS // n))
    for start in range(0, bootstrap, block):
        yield rng.integers(0, n, size=(min(block, bootstrap - start), n))


def _resample_means(Q, bootstrap, seed):
    """Mean of each column of ``Q`` (n, T) over each bootstrap resample of its rows.

    Every resample is applied to every column (paired). A block of resamples becomes a
    (b, n) matrix of counts (how often each run is drawn), and its product with ``Q``
    gives the block's sums: no loop over resamples, memory bounded by the block.

    Returns
    -------
    ndarray, shape (bootstrap, T)
    """
    n, T = Q.shape
    out = np.empty((bootstrap, T))
    start = 0
    for idx in _resample_blocks(n, bootstrap, seed):
        b = idx.shape[0]
        idx += (n * np.arange(b))[:, None]
        counts = np.bincount(idx.ravel(), minlength=b * n).reshape(b, n).astype(float)
        np.matmul(counts, Q, out=out[start:start + b])
        start += b
    return out / n


def _interp_root(x, y):
    """Root in ``x`` of the piecewise-linear interpolation of ``y`` through sorted ``x``.

    Parameters
    ----------
    x : ndarray, shape (T,)
        Strictly increasing abscissae (``ln sigma``), T >= 2.
    y : ndarray, shape (T,) or (B, T)
        Ordinates (``ln L - ln req``), one row per curve.

    Returns
    -------
    ndarray, shape () or (B,)
        The root on the segment whose ends bracket zero (of several, the one with an end
        nearest zero); with no bracket, the end segment whose outer end is nearer zero,
        extrapolated. NaN where that segment is flat.
    """
    y = np.asarray(y, dtype=float)
    Y = np.atleast_2d(y)
    T = x.size
    ya, yb = Y[:, :-1], Y[:, 1:]
    bracket = ya * yb <= 0.0
    near = np.where(bracket, np.minimum(np.abs(ya), np.abs(yb)), np.inf)
    j = np.argmin(near, axis=1)
    end = np.where(np.abs(Y[:, 0]) <= np.abs(Y[:, -1]), 0, T - 2)
    j = np.where(bracket.any(axis=1), j, end)
    rows = np.arange(Y.shape[0])
    x0, x1 = x[j], x[j + 1]
    y0, y1 = Y[rows, j], Y[rows, j + 1]
    with np.errstate(divide="ignore", invalid="ignore"):
        root = np.where(y1 != y0, x0 - y0 * (x1 - x0) / (y1 - y0), np.nan)
    return root.reshape(y.shape[:-1])


def _percentiles(values, confidence):
    """Equal-tailed ``confidence`` percentile interval of ``values``."""
    lo, hi = np.quantile(values, ((1.0 - confidence) / 2.0, (1.0 + confidence) / 2.0))
    return float(lo), float(hi)


def _bootstrap(sigmas, Q, requirement_m, confidence, bootstrap, seed, with_root):
    """Paired bootstrap of the trials.

    Parameters
    ----------
    sigmas : sequence of float, length T
        Trial accuracies, evaluation order, distinct.
    Q : ndarray, shape (n, T)
        Per-run squared norms of the used runs at each trial, m^2.

    Returns
    -------
    root_interval : (float, float) or None
        Percentile interval of the resamples' roots (units of sigma), if ``with_root``.
    landing : ndarray, shape (bootstrap, T)
        The resamples' 3-sigma landing errors at each trial (evaluation order), m.
    """
    landing = 3.0 * np.sqrt(_resample_means(Q, bootstrap, seed))
    if not with_root:
        return None, landing
    order = np.argsort(sigmas)
    x = np.log(np.asarray(sigmas, dtype=float)[order])
    roots = _interp_root(x, np.log(landing[:, order]) - math.log(requirement_m))
    roots = roots[np.isfinite(roots)]  # a resample flat on its segment has no root
    if roots.size == 0:
        return (math.nan, math.nan), landing
    # percentiles of ln sigma, mapped back (an equal-tailed interval is invariant); an
    # end extrapolated along a nearly flat segment can be 0 or infinite
    with np.errstate(over="ignore"):
        lo, hi = np.exp(_percentiles(roots, confidence))
    return (float(lo), float(hi)), landing


def _method(n_used, bootstrap, seed, confidence, requirement_m):
    return (f"Paired bootstrap over the {n_used} runs used: {bootstrap} resamples of the run "
            f"indices (numpy default_rng({seed})), each applied to every trial, give the "
            f"resample's 3-sigma landing error at each trial and its root of the "
            f"piecewise-linear ln L against ln sigma interpolation at {requirement_m:g} m; "
            f"the intervals are the equal-tailed {100 * confidence:g} % percentile intervals "
            f"of those roots and of the landing error at sigma_lincov.")


def _verdict(interval_m, requirement_m, tol):
    lo, hi = interval_m[0] / requirement_m, interval_m[1] / requirement_m
    if 1.0 - tol <= lo and hi <= 1.0 + tol:
        return "LinCov holds"
    if lo > 1.0 + tol:
        return "LinCov optimistic"
    if hi < 1.0 - tol:
        return "LinCov conservative"
    return "inconclusive"


# ---------------------------------------------------------------------------- results
@dataclass(frozen=True)
class Trial:
    """One Monte Carlo campaign at one TRN accuracy.

    Attributes
    ----------
    sigma : float
        TRN instrument accuracy flown, m or rad.
    errors : ndarray, shape (N, 3)
        Landing relative navigation error of every run, m, LVLH; a failed run is NaN.
    landing_3sigma_m : float
        :func:`landing_3sigma` over the runs used (finite at every trial of the solve).
    """

    sigma: float
    errors: np.ndarray
    landing_3sigma_m: float


@dataclass(frozen=True)
class McSolution:
    """Outcome of :func:`solve_requirement`.

    Attributes
    ----------
    status : str
        ``"solved"``, ``"cannot meet"`` (above the requirement down to
        ``sigma_lincov / 1e4``) or ``"any accuracy"`` (below it up to ``sigma_lincov * 1e4``).
    sigma_mc : float or None
        TRN accuracy at which the Monte Carlo 3-sigma landing error is the requirement
        (m or rad); None unless solved.
    interval : (float, float) or None
        Its ``confidence`` interval (paired bootstrap over runs); None unless solved.
    sigma_lincov : float
        LinCov's answer, the first trial.
    ratio : float or None
        ``sigma_mc / sigma_lincov`` (below 1: the Monte Carlo needs a finer instrument).
    converged : bool
        A trial came within ``rtol`` of the requirement; False when ``max_trials`` ran out
        (``sigma_mc`` is then the interpolated root) and for the two unsolved statuses.
    trials : tuple of Trial
        In evaluation order.
    runs, runs_used, runs_failed : int
        Runs per trial, runs finite at every trial, and the difference.
    requirement_m : float
        Landing requirement, 3-sigma, m.
    lincov_landing_mc_m : float
        Monte Carlo 3-sigma landing error at ``sigma_lincov`` (the first trial), m.
    lincov_landing_mc_interval : (float, float)
        Its ``confidence`` interval from the same bootstrap, m.
    verdict : str
        One of :data:`VERDICTS`.
    method : str
        One sentence on the interval method, for reports.
    """

    status: str
    sigma_mc: float | None
    interval: tuple | None
    sigma_lincov: float
    ratio: float | None
    converged: bool
    trials: tuple
    runs: int
    runs_used: int
    runs_failed: int
    requirement_m: float
    lincov_landing_mc_m: float
    lincov_landing_mc_interval: tuple
    verdict: str
    method: str

    def to_json(self):
        """The solution as a dict of plain Python types (``trials`` is their count)."""
        def opt(v):
            return None if v is None else float(v)

        return {
            "status": self.status,
            "sigma_mc": opt(self.sigma_mc),
            "sigma_mc_interval": (None if self.interval is None
                                  else [float(self.interval[0]), float(self.interval[1])]),
            "sigma_lincov": float(self.sigma_lincov),
            "ratio": opt(self.ratio),
            "converged": bool(self.converged),
            "trials": len(self.trials),
            "trial_sigmas": [float(t.sigma) for t in self.trials],
            "trial_landing_3sigma_m": [float(t.landing_3sigma_m) for t in self.trials],
            "requirement_m": float(self.requirement_m),
            "verdict": self.verdict,
            "runs": int(self.runs),
            "runs_used": int(self.runs_used),
            "runs_failed": int(self.runs_failed),
            "lincov_landing_mc_m": float(self.lincov_landing_mc_m),
            "lincov_landing_mc_interval": [float(self.lincov_landing_mc_interval[0]),
                                           float(self.lincov_landing_mc_interval[1])],
            "method": self.method,
        }


# ------------------------------------------------------------------------ the interval
def bootstrap_root_interval(trials, requirement_m, confidence=0.95, bootstrap=2000, seed=0):
    """Confidence interval of the accuracy at which the Monte Carlo meets the requirement.

    Paired bootstrap over runs: ``bootstrap`` resamples of the run indices, drawn from
    ``numpy.random.default_rng(seed)``, each applied to every trial (the runs are paired
    by their seeds); each resample's 3-sigma landing error at every trial gives its root of
    the piecewise-linear interpolation of ``ln L`` against ``ln sigma`` at
    ``ln requirement_m`` (the rule of :class:`McSolution`'s ``sigma_mc``), and the interval
    is the equal-tailed ``confidence`` percentile interval of the roots. Vectorized over
    resamples (a matrix of counts times the per-run squared norms).

    Parameters
    ----------
    trials : sequence of Trial, length >= 2
        Campaigns at distinct sigmas, every one with the same N runs; a run non-finite at
        any trial is left out of all. ``landing_3sigma_m`` is not used (recomputed).
    requirement_m : float
        Landing requirement, 3-sigma, m.
    confidence : float
        Interval level, in (0, 1).
    bootstrap : int
        Number of resamples, >= 100.
    seed : int
        Seed of the resampling generator.

    Returns
    -------
    (float, float)
        Low and high ends of the interval, in the units of sigma (m or rad).

    Raises
    ------
    InputError
        On a bad option, fewer than two trials, repeated sigmas, mismatched run counts or
        fewer than :data:`MIN_RUNS` runs finite at every trial.
    """
    requirement_m = _positive("requirement_m", requirement_m, " m")
    confidence = _inside("confidence", confidence, 0.0, 1.0)
    bootstrap = _count("bootstrap", bootstrap, 100)
    seed = _seed(seed)
    trials = tuple(trials)
    if len(trials) < 2:
        raise InputError(f"trials must hold at least 2 trials (the interpolation needs a "
                         f"slope), got {len(trials)}")
    sigmas, errors = [], []
    for i, t in enumerate(trials):
        sigmas.append(_positive(f"trials[{i}].sigma", t.sigma))
        errors.append(_check_errors(t.errors, f"trials[{i}].errors"))
        if errors[-1].shape[0] != errors[0].shape[0]:
            raise InputError(f"trials[{i}].errors has {errors[-1].shape[0]} runs, trials[0] "
                             f"{errors[0].shape[0]}: the runs must be the same at every trial")
    x = np.sort(np.log(sigmas))
    if np.any(np.diff(x) <= _X_EPS):
        raise InputError(f"trials must be at distinct sigmas, got {sorted(sigmas)}")
    used = _used_runs(errors, "trials")
    interval, _ = _bootstrap(sigmas, _squared_norms(errors, used), requirement_m,
                             confidence, bootstrap, seed, with_root=True)
    return interval


# ------------------------------------------------------------------------ the solve
def _next_x(x, y, slope, widths, x_lo, x_hi):
    """Next trial's ``ln sigma``, or None when the step would repeat an evaluated sigma.

    ``widths`` holds the bracket widths of the previous bracketed steps; this step's is
    appended when the trials bracket the requirement.
    """
    order = np.argsort(x)
    xs, ys = x[order], y[order]
    near = np.argsort(np.abs(y))
    if x.size == 1:
        s, x_best, y_best = slope, x[0], y[0]
    else:
        a, b = near[0], near[1]
        s, x_best, y_best = (y[a] - y[b]) / (x[a] - x[b]), x[a], y[a]
    secant = x_best - y_best / s if (math.isfinite(s) and s > 0.0) else math.nan

    pairs = np.flatnonzero(ys[:-1] * ys[1:] < 0.0)
    if pairs.size:
        j = pairs[np.argmin(np.minimum(np.abs(ys[pairs]), np.abs(ys[pairs + 1])))]
        xa, xb, ya, yb = xs[j], xs[j + 1], ys[j], ys[j + 1]
        width = float(xb - xa)
        if len(widths) >= 2 and width > 0.5 * widths[-2]:
            x_new = 0.5 * (xa + xb)  # not halved in two bracketed steps
        elif xa < secant < xb:
            x_new = secant
        else:
            x_new = xa - ya * (xb - xa) / (yb - ya)
        widths.append(width)
        return float(x_new)

    # unbracketed: the root lies beyond the trials, below the smallest sigma when every L
    # is above the requirement, above the largest when every L is below (L nondecreasing)
    direction = -1.0 if y_best > 0 else 1.0
    edge = xs[0] if direction < 0 else xs[-1]
    if math.isfinite(secant):
        x_new = x_best + min(max(secant - x_best, -_LN_STEP), _LN_STEP)
    else:
        x_new = math.nan
    if not (math.isfinite(x_new) and (x_new - edge) * direction > _X_EPS):
        # flat or non-increasing (a floor), or a secant back into the tried range: the
        # largest step beyond the edge
        x_new = edge + direction * _LN_STEP
    x_new = min(max(x_new, x_lo), x_hi)
    if np.min(np.abs(x - x_new)) <= _X_EPS:
        return None
    return float(x_new)


def solve_requirement(evaluate, sigma_lincov, requirement_m=100.0, rtol=0.01, max_trials=8,
                      slope=1.0, confidence=0.95, bootstrap=2000, seed=0, tol=0.10):
    """Find the TRN accuracy at which the Monte Carlo 3-sigma landing error is the requirement.

    Parameters
    ----------
    evaluate : callable
        ``evaluate(sigma) -> array (N, 3)``: the landing relative navigation error of the
        same N runs (common random numbers) flown at TRN accuracy ``sigma``, m, LVLH; a
        failed run is a row of NaN.
    sigma_lincov : float
        LinCov's required accuracy (m or rad), the first trial.
    requirement_m : float
        Landing requirement, 3-sigma, m.
    rtol : float
        Converged when ``|L / requirement_m - 1| <= rtol``; in (0, 0.5).
    max_trials : int
        Cap on the root-finding trials (>= 2); see the module notes for the one extra
        trial at a search limit.
    slope : float
        ``d ln L / d ln sigma`` for the first step (> 0; LinCov's if known).
    confidence : float
        Level of the intervals, in (0, 1).
    bootstrap : int
        Bootstrap resamples, >= 100.
    seed : int
        Seed of the bootstrap's generator.
    tol : float
        Relative band of the verdict, in (0, 1).

    Returns
    -------
    McSolution

    Raises
    ------
    InputError
        On a bad option (before any evaluation), an ``evaluate`` result not shaped (N, 3)
        or with another N than the first trial's, or fewer than :data:`MIN_RUNS` runs
        finite at every trial.
    """
    if not callable(evaluate):
        raise InputError(f"evaluate must be a callable sigma -> array (N, 3) of landing "
                         f"errors, got {type(evaluate).__name__}")
    sigma_lincov = _positive("sigma_lincov", sigma_lincov, " (m or rad)")
    requirement_m = _positive("requirement_m", requirement_m, " m")
    rtol = _inside("rtol", rtol, 0.0, 0.5)
    max_trials = _count("max_trials", max_trials, 2)
    slope = _positive("slope", slope, " (d ln L / d ln sigma)")
    confidence = _inside("confidence", confidence, 0.0, 1.0)
    bootstrap = _count("bootstrap", bootstrap, 100)
    seed = _seed(seed)
    tol = _inside("tol", tol, 0.0, 1.0)

    ln_req = math.log(requirement_m)
    x_lin = math.log(sigma_lincov)
    x_lo, x_hi = x_lin - _LN_SEARCH, x_lin + _LN_SEARCH
    sigmas, xs, errors = [], [], []

    def fly(sigma):
        name = f"evaluate(sigma={sigma:.6g})"
        e = _check_errors(evaluate(sigma), name)
        if errors and e.shape[0] != errors[0].shape[0]:
            raise InputError(f"{name} returned {e.shape[0]} runs, the first trial "
                             f"{errors[0].shape[0]}: the runs must be the same (common "
                             "random numbers) at every sigma")
        e.setflags(write=False)
        sigmas.append(float(sigma))
        xs.append(math.log(sigma))
        errors.append(e)

    def state():
        used = _used_runs(errors, "evaluate")
        Q = _squared_norms(errors, used)
        return np.array(xs), np.log(3.0 * np.sqrt(Q.mean(axis=0))) - ln_req

    fly(sigma_lincov)
    status, converged, widths, at_limit = "solved", False, [], False
    while True:
        x, y = state()
        if np.any(np.abs(np.expm1(y)) <= rtol):
            converged = True
            if x.size == 1:  # a second trial, across the requirement, for the slope
                fly(math.exp(x[0] + (-math.copysign(rtol, y[0]) - y[0]) / slope))
            break
        bracket = bool(np.any(y > 0) and np.any(y < 0))
        if not bracket:
            if np.all(y > 0) and x.min() <= x_lo + _X_EPS:
                status = "cannot meet"
                break
            if np.all(y < 0) and x.max() >= x_hi - _X_EPS:
                status = "any accuracy"
                break
        if x.size >= max_trials:
            if bracket or at_limit:
                break
            order = np.argsort(x)
            root = float(_interp_root(x[order], y[order]))
            # an extrapolated root must lie beyond the trials, on the side the response
            # points to, within the search range; otherwise (a flat or non-increasing
            # end of the curve: a floor) the trial at the limit decides
            if np.all(y > 0) and not x_lo < root < x.min():
                fly(math.exp(x_lo))
            elif np.all(y < 0) and not x.max() < root < x_hi:
                fly(math.exp(x_hi))
            else:
                break
            at_limit = True
            continue
        x_new = _next_x(x, y, slope, widths, x_lo, x_hi)
        if x_new is None:
            break
        fly(math.exp(x_new))

    used = _used_runs(errors, "evaluate")
    Q = _squared_norms(errors, used)
    landing = 3.0 * np.sqrt(Q.mean(axis=0))
    trials = tuple(Trial(s, e, float(l)) for s, e, l in zip(sigmas, errors, landing))
    solved = status == "solved"
    interval, boot = _bootstrap(sigmas, Q, requirement_m, confidence, bootstrap, seed,
                                with_root=solved)
    sigma_mc = ratio = None
    if solved:
        order = np.argsort(sigmas)
        root = float(_interp_root(np.log(np.asarray(sigmas)[order]),
                                  np.log(landing[order]) - ln_req))
        with np.errstate(over="ignore"):
            sigma_mc = float(np.exp(root))
        ratio = sigma_mc / sigma_lincov
    else:
        converged = False
    lincov_interval = _percentiles(boot[:, 0], confidence)
    n_used = int(used.sum())
    return McSolution(
        status=status, sigma_mc=sigma_mc, interval=interval, sigma_lincov=sigma_lincov,
        ratio=ratio, converged=converged, trials=trials, runs=int(used.size),
        runs_used=n_used, runs_failed=int(used.size) - n_used, requirement_m=requirement_m,
        lincov_landing_mc_m=trials[0].landing_3sigma_m,
        lincov_landing_mc_interval=lincov_interval,
        verdict=_verdict(lincov_interval, requirement_m, tol),
        method=_method(n_used, bootstrap, seed, confidence, requirement_m))
