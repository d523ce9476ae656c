"""Argument checks and the run-count search shared by the statistics modules.

:mod:`validation.statistics` (sigma ratios, bands, power), :mod:`validation.nees` and
:mod:`validation.quantiles` check their levels and run counts here, and find the smallest run
count meeting a monotone condition with :func:`_smallest_n`.
"""

_MIN_RUNS = 2  # a sample sigma needs two runs; the excess kurtosis needs four (NaN below)


# ----------------------------------------------------------------------------- checks
def _check_alpha(alpha, name="alpha"):
    alpha = float(alpha)
    if not 0.0 < alpha < 0.5:
        raise ValueError(f"{name} must lie in (0, 0.5), got {alpha}")
    return alpha


def _check_tol(tol):
    tol = float(tol)
    if not 0.0 < tol < 1.0:
        raise ValueError(f"tol (relative equivalence margin) must lie in (0, 1), got {tol}")
    return tol


def _check_runs(N):
    if int(N) != N or N < _MIN_RUNS:
        raise ValueError(f"the number of runs N must be an integer >= {_MIN_RUNS}, got {N}")
    return int(N)


# ----------------------------------------------------------------- run-count search
def _smallest_n(predicate, n_lo=_MIN_RUNS, n_max=10**7):
    """Smallest integer n >= n_lo with predicate(n) true, for a monotone predicate; None
    when no n up to ``n_max`` satisfies it."""
    if predicate(n_lo):
        return n_lo
    lo, hi = n_lo, max(2 * n_lo, 8)  # predicate(lo) is false
    while not predicate(hi):
        if hi >= n_max:
            return None
        lo, hi = hi, min(2 * hi, n_max)
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if predicate(mid):
            hi = mid
        else:
            lo = mid
    return hi
