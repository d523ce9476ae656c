"""Tail quantiles and requirements: distribution-free quantile intervals, the quantiles of a
Gaussian vector's norm, the binomial requirement test and the runs it needs.

:func:`quantile_interval` (order statistics), :func:`gaussian_norm_cdf` and
:func:`gaussian_norm_quantile` (Imhof's integral: what LinCov's Gaussian predicts for a norm),
:func:`requirement_test` and :func:`runs_for_success` (binomial, distribution-free); all are
re-exported by :mod:`validation.statistics`.
"""

import numpy as np
from scipy import integrate, optimize, stats

from validation.stats_common import _smallest_n

__all__ = ["runs_for_success", "quantile_interval", "gaussian_norm_cdf",
           "gaussian_norm_quantile", "requirement_test"]


# ------------------------------------------------------------------ binomial campaign sizing
def runs_for_success(p, confidence, failures=0):
    """Runs needed to demonstrate a success probability with a given confidence.

    Smallest n such that, if the true success probability were only ``p``, seeing at most
    ``failures`` failures in n runs would have probability at most ``1 - confidence``.
    p = 0.9973 at 90 % -> 852 runs (0 failures), 1440 (1); at 95 % -> 1109, 1756.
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


# ------------------------------------------------------------------ tails, requirements
def quantile_interval(x, p, confidence=0.95):
    """Empirical ``p``-quantile of ``x`` with a distribution-free confidence interval.

    Order statistics: the k-th smallest of N samples lies below the true quantile ``q_p``
    with probability ``1 - BinomCDF(k - 1; N, p)``. The interval ``[x_(l), x_(u)]`` takes
    the largest ``l`` with ``P(x_(l) <= q_p) >= 1 - (1 - confidence) / 2`` and the
    smallest ``u`` with ``P(x_(u) >= q_p) >= 1 - (1 - confidence) / 2``; a bound no order
    statistic of N runs reaches is ``-inf`` / ``inf`` (the 99.73 % quantile needs 1365
    runs for a finite 95 % upper bound).

    Returns
    -------
    (estimate, lo, hi) : floats; the estimate is the order statistic ``ceil(N p)``.
    """
    x = np.sort(np.asarray(x, dtype=float).ravel())
    N = x.size
    if N < 1 or not np.all(np.isfinite(x)):
        raise ValueError("quantile_interval needs at least one finite sample and no NaN")
    p = float(p)
    if not 0.0 < p < 1.0:
        raise ValueError(f"p must lie in (0, 1), got {p}")
    tail = (1.0 - float(confidence)) / 2.0
    k = np.arange(1, N + 1)
    # P(x_(k) <= q_p) = P(Binom(N, p) >= k) = sf(k - 1)
    below = stats.binom.sf(k - 1, N, p)
    ok_lo = np.flatnonzero(below >= 1.0 - tail)
    lo = float(x[ok_lo[-1]]) if ok_lo.size else -np.inf
    # P(x_(k) >= q_p) = P(Binom(N, p) <= k - 1) = cdf(k - 1)
    above = stats.binom.cdf(k - 1, N, p)
    ok_hi = np.flatnonzero(above >= 1.0 - tail)
    hi = float(x[ok_hi[0]]) if ok_hi.size else np.inf
    est = float(x[min(N, max(1, int(np.ceil(N * p)))) - 1])
    return est, lo, hi


def _norm_eigenvalues(cov):
    c = np.asarray(cov, dtype=float)
    if c.ndim != 2 or c.shape[0] != c.shape[1] or not np.all(np.isfinite(c)):
        raise ValueError(f"cov must be a finite square covariance, got shape {c.shape}")
    lam = np.linalg.eigvalsh(0.5 * (c + c.T))
    scale = max(float(np.max(np.abs(lam))), 1e-300)
    if lam[0] < -1e-9 * scale:
        raise ValueError(f"cov is not positive semi-definite (eigenvalue {lam[0]:.3e})")
    return np.clip(lam, 0.0, None)


def gaussian_norm_cdf(cov, r):
    """``P(|e| <= r)`` for ``e ~ N(0, cov)``: the distribution of a weighted sum of
    chi-square(1) terms, by Imhof's integral (deterministic: adaptive quadrature up to a
    point, Fourier quadrature (QAWF) for the oscillating tail; about 1e-10 absolute)."""
    lam = _norm_eigenvalues(cov)
    lam = lam[lam > 1e-14 * lam.max()] if lam.max() > 0 else lam[:0]
    r = float(r)
    if r <= 0 or lam.size == 0:
        return 1.0 if (lam.size == 0 and r >= 0) else 0.0
    x = r * r
    scale = lam.max()
    lam, x = lam / scale, x / scale

    def a_rho(u):
        return (0.5 * np.sum(np.arctan(lam * u)),
                u * np.prod((1.0 + (lam * u) ** 2) ** 0.25))

    def head(u):
        a, rho = a_rho(u)
        return np.sin(a - 0.5 * x * u) / rho

    def tail_cos(u):  # sin(a - w u) = sin(a) cos(w u) - cos(a) sin(w u)
        a, rho = a_rho(u)
        return np.sin(a) / rho

    def tail_sin(u):
        a, rho = a_rho(u)
        return -np.cos(a) / rho

    # the head by adaptive quadrature, the oscillating tail by QAWF (Fourier integrals)
    U = min(20.0 / x, 50.0)  # a few oscillations of sin(x u / 2): QAWF takes the rest
    w = 0.5 * x
    val = integrate.quad(head, 0.0, U, limit=500, epsabs=1e-12, epsrel=1e-10)[0]
    val += integrate.quad(tail_cos, U, np.inf, weight="cos", wvar=w, limlst=200)[0]
    val += integrate.quad(tail_sin, U, np.inf, weight="sin", wvar=w, limlst=200)[0]
    return float(min(1.0, max(0.0, 0.5 - val / np.pi)))


def gaussian_norm_quantile(cov, p):
    """``p``-quantile of ``|e|`` for ``e ~ N(0, cov)`` (inverse of
    :func:`gaussian_norm_cdf`): what LinCov's Gaussian predicts for a norm's quantile."""
    p = float(p)
    if not 0.0 < p < 1.0:
        raise ValueError(f"p must lie in (0, 1), got {p}")
    lam = _norm_eigenvalues(cov)
    top = float(np.sqrt(np.sum(lam)))
    if top == 0:
        return 0.0
    hi = top
    while gaussian_norm_cdf(cov, hi) < p:
        hi *= 2.0
    return float(optimize.brentq(lambda r: gaussian_norm_cdf(cov, r) - p, 0.0, hi,
                                 xtol=1e-12 * top, rtol=1e-12))


def requirement_test(values, limit, p=0.9973, confidence=0.90):
    """Does ``|error| <= limit`` hold with probability ``p``, with ``confidence``?

    Binomial, distribution-free: with ``misses`` runs beyond ``limit`` out of N, the
    requirement is shown met when a true success probability of only ``p`` would give at
    most that many misses with probability at most ``1 - confidence`` (852 runs with no
    miss for 99.73 % at 90 %).

    Returns
    -------
    dict
        ``runs``, ``misses``, ``limit``, ``p``, ``confidence``, ``met`` (bool),
        ``runs_needed`` (runs for the same showing with the misses seen so far:
        :func:`runs_for_success`), ``p_lower`` (one-sided ``confidence`` lower bound on
        the success probability, Clopper-Pearson).
    """
    v = np.asarray(values, dtype=float).ravel()
    if v.size < 1 or not np.all(np.isfinite(v)):
        raise ValueError("requirement_test needs finite values of at least one run")
    limit = float(limit)
    if not (np.isfinite(limit) and limit > 0):
        raise ValueError(f"the requirement must be a positive finite limit, got {limit}")
    N = v.size
    misses = int(np.count_nonzero(v > limit))
    met = bool(stats.binom.cdf(misses, N, 1.0 - p) <= 1.0 - confidence)
    successes = N - misses
    p_lower = (0.0 if successes == 0
               else float(stats.beta.ppf(1.0 - confidence, successes, misses + 1)))
    return {"runs": N, "misses": misses, "limit": limit, "p": p, "confidence": confidence,
            "met": met, "runs_needed": runs_for_success(p, confidence, misses),
            "p_lower": p_lower}
