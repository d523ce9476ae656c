"""NEES: the average normalized estimation error squared over runs, with its chi-square band.

:func:`nees` takes N error vectors against one covariance (solved with a Cholesky factor,
never an inverse) and :func:`nees_series` the same at every output time; both are
re-exported by :mod:`validation.statistics`.
"""

from dataclasses import dataclass

import numpy as np
import pandas as pd
from scipy import linalg, stats

from validation.stats_common import _check_alpha

__all__ = ["NeesResult", "nees", "nees_series"]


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
    """Average NEES of N error vectors against one covariance.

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

