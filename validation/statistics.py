"""Statistical tests for "the Monte Carlo ensemble agrees with LinCov".

Pure functions on numpy arrays; the reference is ``statistics.md`` of the project notes
(every tabulated number there is reproduced by ``tests/test_validation_statistics.py``).

Notation: ``sigma_l`` is a LinCov standard deviation of one component at one time,
``e`` the same component over ``N`` Monte Carlo runs, ``s`` the sample standard deviation
and ``r = s / sigma_l`` the sigma ratio. Under "they agree" with Gaussian errors,
``dof * s**2 / sigma_l**2 ~ chi2(dof)`` with ``dof = N - 1`` (spread about the sample mean)
or ``dof = N`` (spread about zero). All tests are written through the pivot
``Q(p) = p-quantile of s / sigma_true``:

* chi-square: ``Q(p) = sqrt(chi2.ppf(p, dof) / dof)``;
* kurtosis-aware: the same with the effective dof ``2 / [Var(s^2) / sigma^4]``,
  ``Var(s^2) / sigma^4 = 2 / (N - 1) + gamma2 / N`` (about the mean) or
  ``(2 + gamma2) / N`` (about zero), used when the excess kurtosis ``gamma2`` is large;
* bootstrap: quantiles of ``s* / s`` over runs resampled with replacement.

Then the equality test accepts ``Q(alpha/2) <= r <= Q(1 - alpha/2)``, the ``1 - alpha``
confidence interval on the true ratio is ``[r / Q(1 - alpha/2), r / Q(alpha/2)]``, and the
equivalence test ("within +-tol", two one-sided tests at ``alpha`` each) passes when
``(1 - tol) Q(1 - alpha) <= r <= (1 + tol) Q(alpha)``.
"""

from dataclasses import dataclass

import numpy as np
import pandas as pd
from scipy import linalg, stats

__all__ = [
    "SigmaRatioResult",
    "NeesResult",
    "sigma_ratio_test",
    "sigma_ratio_table",
    "equality_band",
    "equivalence_band",
    "mean_limit",
    "min_runs_for_equivalence",
    "runs_to_resolve",
    "power_of_equality",
    "power_of_equivalence",
    "nees",
    "nees_series",
    "allowed_failures",
    "bonferroni_alpha",
    "runs_for_success",
]

#: columns of :func:`sigma_ratio_table`, in order
TABLE_COLUMNS = (
    "output", "time", "N", "dof", "method", "dof_eff", "mean", "mean_over_sigma",
    "mean_limit", "mean_ok", "sigma_mc", "sigma_mc_lo", "sigma_mc_hi", "sigma_lc", "ratio",
    "ratio_lo", "ratio_hi", "equal_lo", "equal_hi", "equal", "p_equal", "equiv_lo",
    "equiv_hi", "equivalent", "outside", "decidable", "gamma2",
)

_MIN_RUNS = 4  # the unbiased excess-kurtosis estimator needs N >= 4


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


def _dof(N, about_zero):
    return int(N) if about_zero else int(N) - 1


def _q_chi2(p, dof):
    """Chi-square pivot quantile sqrt(chi2.ppf(p, dof) / dof); dof may be an array."""
    dof = np.asarray(dof, dtype=float)
    return np.sqrt(stats.chi2.ppf(p, dof) / dof)


# ------------------------------------------------------------------- closed-form bands
def equality_band(N, alpha=0.05, about_zero=False):
    """Acceptance band ``(lo, hi)`` of the sigma ratio for the equality test (Gaussian).

    Parameters
    ----------
    N : int
        Number of Monte Carlo runs.
    alpha : float
        Test level (two-sided).
    about_zero : bool
        Spread about zero (``N`` dof) instead of about the sample mean (``N - 1``).
    """
    N = _check_runs(N)
    alpha = _check_alpha(alpha)
    dof = _dof(N, about_zero)
    return float(_q_chi2(alpha / 2, dof)), float(_q_chi2(1 - alpha / 2, dof))


def equivalence_band(N, alpha=0.05, tol=0.10, about_zero=False):
    """Band ``(lo, hi)`` of the sigma ratio inside which equivalence within +-tol is shown.

    Two one-sided tests at level ``alpha`` each (Gaussian): ``lo = (1 - tol) Q(1 - alpha)``,
    ``hi = (1 + tol) Q(alpha)``. When ``lo > 1`` or ``hi < 1`` even a perfect ratio cannot
    pass: the run count is too small to decide (see :func:`min_runs_for_equivalence`).
    """
    N = _check_runs(N)
    alpha = _check_alpha(alpha)
    tol = _check_tol(tol)
    dof = _dof(N, about_zero)
    return (float((1 - tol) * _q_chi2(1 - alpha, dof)),
            float((1 + tol) * _q_chi2(alpha, dof)))


def mean_limit(N, alpha=0.05):
    """Bound on ``|mean| / sigma_l`` for the mean check: ``z_{1-alpha/2} / sqrt(N)``."""
    N = _check_runs(N)
    alpha = _check_alpha(alpha)
    return float(stats.norm.ppf(1 - alpha / 2) / np.sqrt(N))


def _smallest_n(predicate, n_lo=_MIN_RUNS, n_max=10**8):
    """Smallest integer n >= n_lo with predicate(n) true, for a monotone predicate."""
    if predicate(n_lo):
        return n_lo
    lo, hi = n_lo, max(2 * n_lo, 8)  # predicate(lo) is false
    while not predicate(hi):
        if hi > n_max:
            raise ValueError(f"no run count below {n_max} satisfies the condition")
        lo, hi = hi, 2 * hi
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if predicate(mid):
            hi = mid
        else:
            lo = mid
    return hi


def min_runs_for_equivalence(alpha=0.05, tol=0.10, about_zero=False):
    """Smallest run count at which a ratio of exactly 1 passes the equivalence test.

    167 runs at ``alpha = 0.05``, ``tol = 0.10`` (about the mean): statistics.md's
    "below about N = 200 no observed r can demonstrate agreement within 10 %".
    """
    alpha = _check_alpha(alpha)
    tol = _check_tol(tol)

    def decidable(n):
        lo, hi = equivalence_band(n, alpha, tol, about_zero)
        return lo <= 1.0 <= hi

    return _smallest_n(decidable)


def runs_to_resolve(ratio, alpha=0.05, tol=0.10, about_zero=False):
    """Run count at which an observed ratio would be resolved, assuming it stays the same.

    Resolved means either inside the equivalence band (within +-tol shown) or demonstrably
    outside +-tol (the one-sided ``1 - alpha`` bound beyond ``1 +- tol``). Returns ``None``
    for a ratio exactly on ``1 +- tol`` (never resolved) or not finite.
    """
    alpha = _check_alpha(alpha)
    tol = _check_tol(tol)
    r = float(ratio)
    if not np.isfinite(r) or r <= 0 or np.isclose(r, 1 - tol) or np.isclose(r, 1 + tol):
        return None

    def resolved(n):
        dof = _dof(n, about_zero)
        q_lo, q_hi = float(_q_chi2(alpha, dof)), float(_q_chi2(1 - alpha, dof))
        inside = (1 - tol) * q_hi <= r <= (1 + tol) * q_lo
        outside = r < (1 - tol) * q_lo or r > (1 + tol) * q_hi
        return inside or outside

    return _smallest_n(resolved)


# ------------------------------------------------------------------------------ power
def _pass_probability(N, true_ratio, lo, hi, about_zero):
    """P(lo <= r <= hi) when r = true_ratio * sqrt(chi2(dof) / dof)."""
    dof = _dof(N, about_zero)
    t2 = float(true_ratio) ** 2
    return float(stats.chi2.cdf(dof * hi**2 / t2, dof) - stats.chi2.cdf(dof * lo**2 / t2, dof))


def power_of_equality(N, true_ratio, alpha=0.05, about_zero=False):
    """Probability that the equality test rejects when the true sigma ratio is ``true_ratio``.

    Analytic (chi-square). These are statistics.md's power figures for a 10 % mismatch:
    N=500: 0.86 (ratio 1.10) / 0.91 (ratio 0.90); N=1000: 0.99 / 1.00. At
    ``true_ratio = 1`` it equals ``alpha``.
    """
    lo, hi = equality_band(N, alpha, about_zero)
    if not float(true_ratio) > 0:
        raise ValueError(f"true_ratio must be positive, got {true_ratio}")
    return 1.0 - _pass_probability(N, true_ratio, lo, hi, about_zero)


def power_of_equivalence(N, true_ratio, alpha=0.05, tol=0.10, about_zero=False):
    """Probability that the equivalence test does not pass at the true ratio ``true_ratio``.

    Analytic (chi-square). At ``true_ratio = 1 +- tol`` this is at least ``1 - alpha``
    (0.95) for any N: the test is built so that a 10 % mismatch is claimed "within 10 %"
    at most 5 % of the time. At ``true_ratio = 1`` it is the probability that a perfect
    match fails to be demonstrated (1 below :func:`min_runs_for_equivalence`).
    """
    lo, hi = equivalence_band(N, alpha, tol, about_zero)
    if not float(true_ratio) > 0:
        raise ValueError(f"true_ratio must be positive, got {true_ratio}")
    if lo > hi:
        return 1.0
    return 1.0 - _pass_probability(N, true_ratio, lo, hi, about_zero)


# ------------------------------------------------------------------- sigma ratio test
@dataclass(frozen=True)
class SigmaRatioResult:
    """Outcome of :func:`sigma_ratio_test` for one component at one time.

    Attributes
    ----------
    N, dof : int
        Runs and degrees of freedom (``N - 1`` about the mean, ``N`` about zero).
    method : str
        Pivot used for the bands: ``"chi2"``, ``"kurtosis"`` (effective dof) or
        ``"bootstrap"``.
    dof_eff : float
        Kurtosis-aware effective degrees of freedom ``2 / [Var(s^2) / sigma^4]``.
    mean, mean_over_sigma, mean_limit, mean_ok
        Sample mean (units of ``e``), mean / sigma_l, the bound ``z / sqrt(N)`` and the
        check ``|mean_over_sigma| <= mean_limit``.
    s, sigma_l, ratio : float
        Sample sigma, LinCov sigma and ``ratio = s / sigma_l``.
    ci : tuple of float
        ``1 - alpha`` confidence interval on the true ratio sigma_MC / sigma_l.
    equal_band, equal
        Acceptance band for ``ratio`` and the equality-test outcome.
    p_equal : float
        Two-sided p-value of the equality test.
    equiv_band, equivalent
        Equivalence band for ``ratio`` and whether agreement within +-tol is shown.
    outside : bool
        Demonstrated non-equivalence: the one-sided ``1 - alpha`` bound on the true ratio
        lies beyond ``1 +- tol``.
    decidable : bool
        False when even ``ratio = 1`` could not pass the equivalence test.
    gamma2 : float
        Sample excess kurtosis (unbiased estimator; 0 for a Gaussian).
    alpha, tol : float
        Test level and relative equivalence margin.
    """

    N: int
    dof: int
    method: str
    dof_eff: float
    mean: float
    mean_over_sigma: float
    mean_limit: float
    mean_ok: bool
    s: float
    sigma_l: float
    ratio: float
    ci: tuple
    equal_band: tuple
    equal: bool
    p_equal: float
    equiv_band: tuple
    equivalent: bool
    outside: bool
    decidable: bool
    gamma2: float
    alpha: float
    tol: float


def _ratio_arrays(E, sigma_l, about_zero, alpha, tol, kurtosis_threshold, bootstrap, rng):
    """Vectorized sigma-ratio statistics over columns.

    Parameters
    ----------
    E : ndarray, shape (N, K)
        Samples of K components over N runs (validated, finite).
    sigma_l : ndarray, shape (K,)
        LinCov sigmas (validated, positive).

    Returns
    -------
    dict of ndarray, shape (K,) each
    """
    N, K = E.shape
    dof = _dof(N, about_zero)
    mean = E.mean(axis=0)
    if about_zero:
        s2 = np.mean(E * E, axis=0)
    else:
        s2 = E.var(axis=0, ddof=1)
    s = np.sqrt(s2)
    ratio = s / sigma_l

    with np.errstate(divide="ignore", invalid="ignore"):
        gamma2 = np.asarray(stats.kurtosis(E, axis=0, fisher=True, bias=False), dtype=float)
    gamma2 = np.where(s > 0, gamma2, np.nan)
    rel_var = (2.0 + gamma2) / N if about_zero else 2.0 / (N - 1) + gamma2 / N
    with np.errstate(divide="ignore", invalid="ignore"):
        dof_eff = np.where(rel_var > 0, 2.0 / rel_var, np.inf)
    widen = np.nan_to_num(gamma2, nan=-np.inf) > kurtosis_threshold
    dof_used = np.where(widen, dof_eff, float(dof))

    probs = (alpha / 2, 1 - alpha / 2, alpha, 1 - alpha)
    Q = np.empty((4, K))
    for i, p in enumerate(probs):
        Q[i] = _q_chi2(p, dof_used)
    method = np.where(widen, "kurtosis", "chi2").astype(object)
    # p-value of the equality test under the chi-square pivot (effective dof where widened)
    u = dof_used * ratio**2
    cdf = stats.chi2.cdf(u, dof_used)
    p_equal = np.minimum(1.0, 2.0 * np.minimum(cdf, 1.0 - cdf))

    if bootstrap and widen.any():
        for k in np.flatnonzero(widen):
            idx = rng.integers(0, N, size=(bootstrap, N))
            eb = E[idx, k]
            if about_zero:
                sb = np.sqrt(np.mean(eb * eb, axis=1))
            else:
                sb = np.std(eb, axis=1, ddof=1)
            q = sb / s[k]
            Q[:, k] = np.quantile(q, probs)
            # null distribution of r is approximated by that of q = s*/s
            frac = np.mean(q <= ratio[k])
            p_equal[k] = min(1.0, 2.0 * min(frac, 1.0 - frac) + 1.0 / bootstrap)
            method[k] = "bootstrap"

    q_eq_lo, q_eq_hi, q_a, q_1a = Q
    equal_lo, equal_hi = q_eq_lo, q_eq_hi
    equiv_lo, equiv_hi = (1 - tol) * q_1a, (1 + tol) * q_a
    z = stats.norm.ppf(1 - alpha / 2)
    m_over = mean / sigma_l
    m_lim = z / np.sqrt(N)
    return {
        "N": np.full(K, N),
        "dof": np.full(K, dof),
        "method": method,
        "dof_eff": dof_eff,
        "mean": mean,
        "mean_over_sigma": m_over,
        "mean_limit": np.full(K, m_lim),
        "mean_ok": np.abs(m_over) <= m_lim,
        "sigma_mc": s,
        "sigma_mc_lo": s / equal_hi,
        "sigma_mc_hi": s / equal_lo,
        "sigma_lc": sigma_l,
        "ratio": ratio,
        "ratio_lo": ratio / equal_hi,
        "ratio_hi": ratio / equal_lo,
        "equal_lo": equal_lo,
        "equal_hi": equal_hi,
        "equal": (equal_lo <= ratio) & (ratio <= equal_hi),
        "p_equal": p_equal,
        "equiv_lo": equiv_lo,
        "equiv_hi": equiv_hi,
        "equivalent": (equiv_lo <= ratio) & (ratio <= equiv_hi),
        "outside": (ratio < (1 - tol) * q_a) | (ratio > (1 + tol) * q_1a),
        "decidable": (equiv_lo <= 1.0) & (1.0 <= equiv_hi),
        "gamma2": gamma2,
    }


def _check_options(alpha, tol, kurtosis_threshold, bootstrap, rng):
    alpha = _check_alpha(alpha)
    tol = _check_tol(tol)
    kurtosis_threshold = float(kurtosis_threshold)
    if not kurtosis_threshold >= 0:
        raise ValueError(f"kurtosis_threshold must be >= 0 (the band is only ever widened), "
                         f"got {kurtosis_threshold}")
    if int(bootstrap) != bootstrap or bootstrap < 0:
        raise ValueError(f"bootstrap must be a non-negative number of resamples, got {bootstrap}")
    bootstrap = int(bootstrap)
    if bootstrap and bootstrap < 100:
        raise ValueError(f"bootstrap needs at least 100 resamples for 5 % quantiles, got {bootstrap}")
    if bootstrap and not isinstance(rng, np.random.Generator):
        raise ValueError("bootstrap resampling needs a seeded numpy.random.Generator as rng")
    return alpha, tol, kurtosis_threshold, bootstrap


def sigma_ratio_test(e, sigma_l, about_zero=False, alpha=0.05, tol=0.10,
                     kurtosis_threshold=1.0, bootstrap=0, rng=None):
    """Compare the Monte Carlo spread of one component with its LinCov sigma.

    Parameters
    ----------
    e : array_like, shape (N,)
        The component over N Monte Carlo runs (any unit; SI by convention).
    sigma_l : float
        LinCov standard deviation, same unit as ``e``; must be positive.
    about_zero : bool
        Sample sigma about zero (``sum e^2 / N``, N dof), for a LinCov prediction of the
        spread about zero; default about the sample mean (N - 1 dof).
    alpha : float
        Level of the equality test (two-sided) and of each one-sided equivalence test.
    tol : float
        Relative equivalence margin (0.10: "within 10 %").
    kurtosis_threshold : float
        Above this sample excess kurtosis the bands use the kurtosis-aware effective dof
        (or the bootstrap when ``bootstrap > 0``).
    bootstrap : int
        Number of bootstrap resamples over runs for heavy-tailed samples (0: none).
    rng : numpy.random.Generator, optional
        Seeded generator for the bootstrap.

    Returns
    -------
    SigmaRatioResult
    """
    alpha, tol, kurtosis_threshold, bootstrap = _check_options(
        alpha, tol, kurtosis_threshold, bootstrap, rng)
    e = np.asarray(e, dtype=float)
    if e.ndim != 1:
        raise ValueError(f"e must be one component over runs, shape (N,), got shape {e.shape}")
    _check_runs(e.shape[0])
    if not np.all(np.isfinite(e)):
        raise ValueError(f"e holds {np.count_nonzero(~np.isfinite(e))} non-finite samples")
    sigma_l = float(sigma_l)
    if not (np.isfinite(sigma_l) and sigma_l > 0):
        raise ValueError(f"sigma_l must be a positive finite standard deviation, got {sigma_l}")
    a = _ratio_arrays(e[:, None], np.array([sigma_l]), about_zero, alpha, tol,
                      kurtosis_threshold, bootstrap, rng)
    v = {k: x[0] for k, x in a.items()}
    return SigmaRatioResult(
        N=int(v["N"]), dof=int(v["dof"]), method=str(v["method"]), dof_eff=float(v["dof_eff"]),
        mean=float(v["mean"]), mean_over_sigma=float(v["mean_over_sigma"]),
        mean_limit=float(v["mean_limit"]), mean_ok=bool(v["mean_ok"]),
        s=float(v["sigma_mc"]), sigma_l=sigma_l, ratio=float(v["ratio"]),
        ci=(float(v["ratio_lo"]), float(v["ratio_hi"])),
        equal_band=(float(v["equal_lo"]), float(v["equal_hi"])), equal=bool(v["equal"]),
        p_equal=float(v["p_equal"]),
        equiv_band=(float(v["equiv_lo"]), float(v["equiv_hi"])),
        equivalent=bool(v["equivalent"]), outside=bool(v["outside"]),
        decidable=bool(v["decidable"]), gamma2=float(v["gamma2"]), alpha=alpha, tol=tol,
    )


def sigma_ratio_table(E, sigma_l, names, times, about_zero=False, alpha=0.05, tol=0.10,
                      kurtosis_threshold=1.0, bootstrap=0, rng=None):
    """Sigma-ratio tests over many components and output times at once.

    Parameters
    ----------
    E : array_like, shape (N, T, C)
        C components at T output times over N runs.
    sigma_l : array_like, shape (T, C)
        LinCov sigmas, positive.
    names : sequence of str, length C
        Component names.
    times : array_like, shape (T,)
        Output times, s.
    about_zero, alpha, tol, kurtosis_threshold, bootstrap, rng
        As in :func:`sigma_ratio_test`; the bootstrap draws from ``rng`` component by
        component in row order, so a seeded generator gives a reproducible table.

    Returns
    -------
    pandas.DataFrame
        One row per (output, time), output-major, with the columns of ``TABLE_COLUMNS``
        (``ratio_lo``/``ratio_hi``: ``1 - alpha`` interval on the true ratio;
        ``sigma_mc_lo``/``sigma_mc_hi``: the same on the Monte Carlo sigma).
    """
    alpha, tol, kurtosis_threshold, bootstrap = _check_options(
        alpha, tol, kurtosis_threshold, bootstrap, rng)
    E = np.asarray(E, dtype=float)
    if E.ndim != 3:
        raise ValueError(f"E must have shape (N, T, C), got shape {E.shape}")
    N, T, C = E.shape
    _check_runs(N)
    sigma_l = np.asarray(sigma_l, dtype=float)
    if sigma_l.shape != (T, C):
        raise ValueError(f"sigma_l must have shape (T, C) = {(T, C)}, got {sigma_l.shape}")
    names = [str(n) for n in names]
    if len(names) != C:
        raise ValueError(f"names must hold C = {C} names, got {len(names)}")
    if len(set(names)) != C:
        raise ValueError("component names must be unique")
    times = np.asarray(times, dtype=float)
    if times.shape != (T,):
        raise ValueError(f"times must have shape (T,) = {(T,)}, got {times.shape}")
    bad = ~np.isfinite(E)
    if bad.any():
        c = sorted({names[j] for j in np.nonzero(bad)[2]})
        raise ValueError(f"E holds {np.count_nonzero(bad)} non-finite samples (components {c}); "
                         "drop failed runs before comparing")
    bad = ~(np.isfinite(sigma_l) & (sigma_l > 0))
    if bad.any():
        t_i, c_i = np.nonzero(bad)
        raise ValueError(f"sigma_l must be positive and finite; first offender: component "
                         f"{names[c_i[0]]!r} at time {times[t_i[0]]} s ({sigma_l[t_i[0], c_i[0]]})")
    # output-major columns: (N, C*T)
    flat = np.transpose(E, (0, 2, 1)).reshape(N, C * T)
    a = _ratio_arrays(flat, sigma_l.T.reshape(C * T), about_zero, alpha, tol,
                      kurtosis_threshold, bootstrap, rng)
    a["output"] = np.repeat(np.array(names, dtype=object), T)
    a["time"] = np.tile(times, C)
    return pd.DataFrame({k: a[k] for k in TABLE_COLUMNS})


# ------------------------------------------------------------------------------- NEES
@dataclass(frozen=True)
class NeesResult:
    """Average normalized estimation error squared over runs, with its chi-square band.

    Attributes
    ----------
    mean : float
        ``(1/N) sum_k e_k^T P^-1 e_k``.
    lo, hi : float
        ``1 - alpha`` band: ``N * mean ~ chi2(N * n)``.
    inside : bool
        ``lo <= mean <= hi``.
    N, n : int
        Runs and state dimension.
    values : ndarray, shape (N,)
        Per-run NEES.
    """

    mean: float
    lo: float
    hi: float
    inside: bool
    N: int
    n: int
    values: np.ndarray


def _cholesky(P, what="P"):
    P = np.asarray(P, dtype=float)
    if P.ndim != 2 or P.shape[0] != P.shape[1]:
        raise ValueError(f"{what} must be a square covariance matrix, got shape {P.shape}")
    if not np.all(np.isfinite(P)):
        raise ValueError(f"{what} holds non-finite entries")
    scale = np.max(np.abs(P))
    if np.max(np.abs(P - P.T)) > 1e-9 * scale:
        raise ValueError(f"{what} is not symmetric (max |P - P^T| = {np.max(np.abs(P - P.T)):.3e})")
    try:
        return np.linalg.cholesky(0.5 * (P + P.T))
    except np.linalg.LinAlgError:
        w = np.linalg.eigvalsh(0.5 * (P + P.T))
        raise ValueError(f"{what} is not positive definite (smallest eigenvalue {w[0]:.3e}); "
                         "NEES needs a full-rank covariance") from None


def nees(e, P, alpha=0.05):
    """Average NEES of N error vectors against one covariance (statistics.md).

    Parameters
    ----------
    e : array_like, shape (N, n)
        Error vectors over N runs (e.g. position and velocity, m and m/s).
    P : array_like, shape (n, n)
        Covariance predicted for them (LinCov or filter), symmetric positive definite.
    alpha : float
        Band level: the band holds ``1 - alpha`` of the mean NEES under consistency.

    Returns
    -------
    NeesResult
        Solved with a Cholesky factor, never an inverse.

    Raises
    ------
    ValueError
        If ``P`` is not symmetric positive definite or shapes disagree.
    """
    alpha = _check_alpha(alpha)
    e = np.asarray(e, dtype=float)
    if e.ndim != 2:
        raise ValueError(f"e must have shape (N, n), got shape {e.shape}")
    N, n = e.shape
    if N < 1:
        raise ValueError("nees needs at least one run")
    if not np.all(np.isfinite(e)):
        raise ValueError(f"e holds {np.count_nonzero(~np.isfinite(e))} non-finite entries")
    P = np.asarray(P, dtype=float)
    if P.shape != (n, n):
        raise ValueError(f"P must have shape (n, n) = {(n, n)}, got {P.shape}")
    L = _cholesky(P)
    y = linalg.solve_triangular(L, e.T, lower=True)
    values = np.sum(y * y, axis=0)
    m = float(values.mean())
    lo = float(stats.chi2.ppf(alpha / 2, N * n) / N)
    hi = float(stats.chi2.ppf(1 - alpha / 2, N * n) / N)
    return NeesResult(mean=m, lo=lo, hi=hi, inside=bool(lo <= m <= hi), N=N, n=n, values=values)


def nees_series(E, P, times, alpha=0.05):
    """Average NEES at every output time.

    Parameters
    ----------
    E : array_like, shape (N, T, n)
        Error vectors over N runs at T times.
    P : array_like, shape (T, n, n)
        Covariances at the same times.
    times : array_like, shape (T,)
        Output times, s.
    alpha : float
        Band level.

    Returns
    -------
    pandas.DataFrame
        Columns ``time, nees, lo, hi, inside``, one row per time.
    """
    E = np.asarray(E, dtype=float)
    P = np.asarray(P, dtype=float)
    times = np.asarray(times, dtype=float)
    if E.ndim != 3:
        raise ValueError(f"E must have shape (N, T, n), got shape {E.shape}")
    N, T, n = E.shape
    if P.shape != (T, n, n):
        raise ValueError(f"P must have shape (T, n, n) = {(T, n, n)}, got {P.shape}")
    if times.shape != (T,):
        raise ValueError(f"times must have shape (T,) = {(T,)}, got {times.shape}")
    rows = []
    for j in range(T):
        try:
            r = nees(E[:, j, :], P[j], alpha)
        except ValueError as exc:
            raise ValueError(f"at time {times[j]} s (index {j}): {exc}") from None
        rows.append((times[j], r.mean, r.lo, r.hi, r.inside))
    return pd.DataFrame(rows, columns=["time", "nees", "lo", "hi", "inside"])


# ------------------------------------------------------------- many tests, campaigns
def allowed_failures(M, alpha=0.05, quantile=0.99):
    """Largest failure count among M independent level-alpha tests that is not alarming.

    The binomial ``quantile`` of Binomial(M, alpha): M=200, alpha=0.05 -> 18
    (statistics.md). Tests correlated in time fail in clusters, which makes the count
    more variable than binomial; use :func:`bonferroni_alpha` in that case.
    """
    if int(M) != M or M < 0:
        raise ValueError(f"M must be a non-negative count of comparisons, got {M}")
    alpha = _check_alpha(alpha)
    quantile = float(quantile)
    if not 0.0 < quantile < 1.0:
        raise ValueError(f"quantile must lie in (0, 1), got {quantile}")
    if M == 0:
        return 0
    return int(stats.binom.ppf(quantile, int(M), alpha))


def bonferroni_alpha(alpha, M):
    """Per-test level ``alpha / M`` keeping the family-wise error rate at most alpha."""
    alpha = _check_alpha(alpha)
    if int(M) != M or M < 1:
        raise ValueError(f"M must be a positive count of comparisons, got {M}")
    return alpha / int(M)


def runs_for_success(p, confidence, failures=0):
    """Runs needed to demonstrate a success probability with a given confidence.

    Smallest n such that, if the true success probability were only ``p``, seeing at most
    ``failures`` failures in n runs would have probability at most ``1 - confidence``.
    statistics.md: p = 0.9973 at 90 % -> 852 runs (0 failures), 1440 (1); at 95 % -> 1109,
    1756.
    """
    p = float(p)
    confidence = float(confidence)
    if not 0.0 < p < 1.0:
        raise ValueError(f"p must lie in (0, 1), got {p}")
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must lie in (0, 1), got {confidence}")
    if int(failures) != failures or failures < 0:
        raise ValueError(f"failures must be a non-negative integer, got {failures}")
    failures = int(failures)
    q = 1.0 - p
    return _smallest_n(lambda n: stats.binom.cdf(failures, n, q) <= 1.0 - confidence,
                       n_lo=failures + 1)
