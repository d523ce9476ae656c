"""Statistical tests for "the Monte Carlo ensemble agrees with LinCov".

Pure functions on numpy arrays. docs/validation.md gives the reasoning and the tables;
every tabulated number there is reproduced by ``tests/test_validation_statistics.py``.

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

NEES (:mod:`validation.nees`) and the tail quantiles, requirement tests and binomial sizing
(:mod:`validation.quantiles`) are modules of their own, re-exported here, so that every test
is importable from this module.
"""

from dataclasses import dataclass

import numpy as np
import pandas as pd
from scipy import special, stats

from validation.nees import NeesResult, nees, nees_series  # re-exported (__all__)
from validation.quantiles import (gaussian_norm_cdf, gaussian_norm_quantile,  # re-exported
                                  quantile_interval, requirement_test, runs_for_success)
from validation.stats_common import _check_alpha, _check_runs, _check_tol, _smallest_n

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
    "outside_pvalue",
    "detectable_ratios",
    "runs_to_detect",
    "runs_to_agree",
    "holm",
    "quantile_interval",
    "gaussian_norm_cdf",
    "gaussian_norm_quantile",
    "requirement_test",
    "bonferroni_alpha",
    "runs_for_success",
]

#: columns of :func:`sigma_ratio_table`, in order
TABLE_COLUMNS = (
    "output", "time", "N", "dof", "method", "dof_eff", "mean", "mean_over_sigma",
    "mean_limit", "mean_ok", "sigma_mc", "sigma_mc_lo", "sigma_mc_hi", "sigma_lc", "ratio",
    "ratio_lo", "ratio_hi", "equal_lo", "equal_hi", "equal", "p_equal", "equiv_lo",
    "equiv_hi", "equivalent", "outside", "p_outside", "decidable", "gamma2",
)


# --------------------------------------------------------------------- chi-square pivots
def _dof(N, about_zero):
    return int(N) if about_zero else int(N) - 1


def _chi2_ppf(p, dof):
    """``scipy.stats.chi2.ppf`` through the incomplete gamma function (no per-call
    distribution overhead; the same values to round-off)."""
    return 2.0 * special.gammaincinv(0.5 * np.asarray(dof, dtype=float), p)


def _chi2_cdf(x, dof):
    return special.gammainc(0.5 * np.asarray(dof, dtype=float), 0.5 * np.asarray(x, dtype=float))


def _chi2_sf(x, dof):
    return special.gammaincc(0.5 * np.asarray(dof, dtype=float), 0.5 * np.asarray(x, dtype=float))


def _q_chi2(p, dof):
    """Chi-square pivot quantile sqrt(chi2.ppf(p, dof) / dof); dof may be an array."""
    dof = np.asarray(dof, dtype=float)
    return np.sqrt(_chi2_ppf(p, dof) / dof)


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




def min_runs_for_equivalence(alpha=0.05, tol=0.10, about_zero=False):
    """Smallest run count at which a ratio of exactly 1 passes the equivalence test.

    167 runs at ``alpha = 0.05``, ``tol = 0.10`` (about the mean): below about N = 200 no
    observed ratio can demonstrate agreement within 10 %.
    """
    alpha = _check_alpha(alpha)
    tol = _check_tol(tol)

    def decidable(n):
        lo, hi = equivalence_band(n, alpha, tol, about_zero)
        return lo <= 1.0 <= hi

    return _smallest_n(decidable)


def runs_to_resolve(ratio, alpha=0.05, tol=0.10, about_zero=False, level=None, n_max=10**7):
    """Run count at which an observed ratio would be resolved, assuming it stays the same.

    Resolved means either inside the equivalence band (within +-tol shown, two one-sided
    tests at ``alpha``) or demonstrably outside +-tol (the one-sided test against the
    nearer edge rejects at ``level``, the per-item level of the campaign's family-wise
    rule; default ``alpha``). Returns ``None`` for a ratio that no run count up to
    ``n_max`` resolves (one on or within about 1e-3 of ``1 +- tol``), or not finite.
    Never raises for a finite ratio.
    """
    alpha = _check_alpha(alpha)
    tol = _check_tol(tol)
    level = alpha if level is None else _check_alpha(level, "level")
    r = float(ratio)
    if not np.isfinite(r) or r < 0:
        return None

    def resolved(n):
        dof = _dof(n, about_zero)
        inside = ((1 - tol) * float(_q_chi2(1 - alpha, dof)) <= r
                  <= (1 + tol) * float(_q_chi2(alpha, dof)))
        return inside or outside_pvalue(r, dof, tol) <= level

    return _smallest_n(resolved, n_max=n_max)


def outside_pvalue(ratio, dof, tol=0.10):
    """p-value of "the true sigma ratio lies outside ``1 +- tol``" (Gaussian pivot).

    The smaller of the two one-sided p-values against the band's edges:
    ``P(R >= r | true ratio 1 + tol)`` and ``P(R <= r | true ratio 1 - tol)``, with
    ``R = true ratio * sqrt(chi2(dof) / dof)``. Under any true ratio inside the band a
    rejection at ``p <= a`` has probability at most ``a`` (plus the far edge's share,
    negligible). ``ratio`` and ``dof`` broadcast; ``ratio`` may be 0 or inf.
    """
    r = np.asarray(ratio, dtype=float)
    dof = np.asarray(dof, dtype=float)
    with np.errstate(over="ignore", invalid="ignore"):
        p_hi = _chi2_sf(dof * (r / (1 + tol)) ** 2, dof)
        p_lo = _chi2_cdf(dof * (r / (1 - tol)) ** 2, dof)
    p = np.minimum(p_hi, p_lo)
    return float(p) if p.ndim == 0 else p


def detectable_ratios(N, level, tol=0.10, power=0.80, about_zero=False):
    """``(low, high)``: true ratios shown outside ``1 +- tol`` with probability ``power``.

    A true ratio at or above ``high`` (or at or below ``low``) on one item makes its
    one-sided test at ``level`` reject with probability at least ``power``:
    ``high = (1 + tol) Q(1 - level) / Q(1 - power)``, ``low = (1 - tol) Q(level) /
    Q(power)``. With the campaign's per-item level this is the smallest mismatch the
    campaign detects ("disagree") with that probability.
    """
    N = _check_runs(N)
    level = _check_alpha(level, "level")
    tol = _check_tol(tol)
    power = float(power)
    if not 0.5 <= power < 1.0:
        raise ValueError(f"power must lie in [0.5, 1), got {power}")
    dof = _dof(N, about_zero)
    hi = (1 + tol) * float(_q_chi2(1 - level, dof)) / float(_q_chi2(1 - power, dof))
    lo = (1 - tol) * float(_q_chi2(level, dof)) / float(_q_chi2(power, dof))
    return lo, hi


def runs_to_detect(true_ratio, level, tol=0.10, power=0.80, about_zero=False, n_max=10**7):
    """Smallest N at which a true ratio outside ``1 +- tol`` is shown outside with
    probability ``power`` by a one-sided test at ``level``; None for a ratio inside the
    band (never "shown outside" by design) or beyond ``n_max``."""
    t = float(true_ratio)
    tol = _check_tol(tol)
    if not np.isfinite(t) or t <= 0:
        raise ValueError(f"true_ratio must be positive and finite, got {true_ratio}")
    if 1 - tol <= t <= 1 + tol:
        return None

    def enough(n):
        lo, hi = detectable_ratios(n, level, tol, power, about_zero)
        return t >= hi or t <= lo

    return _smallest_n(enough, n_max=n_max)


def runs_to_agree(items, alpha=0.05, tol=0.10, power=0.80, about_zero=False):
    """Runs at which ``items`` checkpoint items that truly agree (ratio 1) all pass their
    equivalence tests with probability at least ``power`` (union bound: each fails with
    probability at most ``(1 - power) / items``, whatever their correlation)."""
    alpha = _check_alpha(alpha)
    items = int(items)
    if items < 1:
        raise ValueError(f"items must be a positive count, got {items}")
    miss = (1.0 - float(power)) / items

    def enough(n):
        lo, hi = equivalence_band(n, alpha, tol, about_zero)
        return lo <= 1.0 <= hi and _pass_probability(n, 1.0, lo, hi, about_zero) >= 1 - miss

    return _smallest_n(enough)


def holm(pvalues, alpha):
    """Holm's step-down rejections (boolean array) of ``pvalues`` at family-wise ``alpha``
    (valid under any dependence between the tests)."""
    p = np.asarray(pvalues, dtype=float)
    out = np.zeros(p.shape, dtype=bool)
    m = p.size
    if m == 0:
        return out
    order = np.argsort(p, kind="stable")
    for i, k in enumerate(order):
        if not p[k] <= alpha / (m - i):
            break
        out[k] = True
    return out


# ------------------------------------------------------------------------------ power
def _pass_probability(N, true_ratio, lo, hi, about_zero):
    """P(lo <= r <= hi) when r = true_ratio * sqrt(chi2(dof) / dof)."""
    dof = _dof(N, about_zero)
    t2 = float(true_ratio) ** 2
    return float(_chi2_cdf(dof * hi**2 / t2, dof) - _chi2_cdf(dof * lo**2 / t2, dof))


def power_of_equality(N, true_ratio, alpha=0.05, about_zero=False):
    """Probability that the equality test rejects when the true sigma ratio is ``true_ratio``.

    Analytic (chi-square). The power figures for a 10 % mismatch are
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


def _excess_kurtosis(E, mean, spread):
    """Unbiased sample excess kurtosis of each column (``scipy.stats.kurtosis(...,
    bias=False)``, from the central moments in one pass); NaN where N < 4 or a column
    has no spread."""
    N, K = E.shape
    if N < 4:
        return np.full(K, np.nan)
    d = E - mean
    d2 = d * d
    m2 = d2.mean(axis=0)
    m4 = np.einsum("ij,ij->j", d2, d2) / N
    with np.errstate(divide="ignore", invalid="ignore"):
        g2 = m4 / (m2 * m2) - 3.0
        G2 = ((N + 1.0) * g2 + 6.0) * (N - 1.0) / ((N - 2.0) * (N - 3.0))
    return np.where(spread, G2, np.nan)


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
        s2 = np.einsum("ij,ij->j", E, E) / N
    else:
        s2 = E.var(axis=0, ddof=1)
    s = np.sqrt(s2)
    # a LinCov sigma of zero: an exact match when the Monte Carlo spread is zero too
    # (ratio 1), infinitely outside otherwise
    both_zero = (sigma_l == 0) & (s == 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(both_zero, 1.0, s / sigma_l)

    gamma2 = _excess_kurtosis(E, mean, s > 0)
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
    with np.errstate(over="ignore", invalid="ignore"):
        u = dof_used * ratio**2
    cdf = _chi2_cdf(u, dof_used)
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
    p_outside = np.where(both_zero, 1.0, outside_pvalue(ratio, dof_used, tol))
    equal_lo, equal_hi = q_eq_lo, q_eq_hi
    equiv_lo, equiv_hi = (1 - tol) * q_1a, (1 + tol) * q_a
    z = stats.norm.ppf(1 - alpha / 2)
    with np.errstate(divide="ignore", invalid="ignore"):
        m_over = np.where(both_zero, 0.0, mean / sigma_l)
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
        "p_outside": p_outside,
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
    if not (np.isfinite(sigma_l) and sigma_l >= 0):
        raise ValueError(f"sigma_l must be a finite standard deviation >= 0, got {sigma_l}")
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
    bad = ~(np.isfinite(sigma_l) & (sigma_l >= 0))
    if bad.any():
        t_i, c_i = np.nonzero(bad)
        raise ValueError(f"sigma_l must be finite and >= 0; first offender: component "
                         f"{names[c_i[0]]!r} at time {times[t_i[0]]} s ({sigma_l[t_i[0], c_i[0]]})")
    # output-major columns: (N, C*T)
    flat = np.transpose(E, (0, 2, 1)).reshape(N, C * T)
    a = _ratio_arrays(flat, sigma_l.T.reshape(C * T), about_zero, alpha, tol,
                      kurtosis_threshold, bootstrap, rng)
    a["output"] = np.repeat(np.array(names, dtype=object), T)
    a["time"] = np.tile(times, C)
    return pd.DataFrame({k: a[k] for k in TABLE_COLUMNS})


# ---------------------------------------------------------------------------- many tests
def bonferroni_alpha(alpha, M):
    """Per-test level ``alpha / M`` keeping the family-wise error rate at most alpha."""
    alpha = _check_alpha(alpha)
    if int(M) != M or M < 1:
        raise ValueError(f"M must be a positive count of comparisons, got {M}")
    return alpha / int(M)
