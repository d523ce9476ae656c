"""Calibration of the verdict: its false-alarm rates and power, measured on synthetic campaigns.

A synthetic campaign holds the headline outputs of N runs at T output times, drawn from a
Gaussian whose sigma is known (LinCov's, by construction), correlated as real campaigns are:
across outputs (position and velocity errors along the LVLH axes share their sources) and
across times (a run's error at one output time follows from the same initial draws and
noise history as at the next: an AR(1) process with correlation ``rho`` between
neighbouring times, 0.98 by default). A mismatch multiplies one headline output by a
factor over a window of output times around one checkpoint, so that the true sigma ratio
of that checkpoint item (and of its neighbouring history items) is the factor.

:func:`campaign_verdict` reaches the verdict of one synthetic campaign with the same
per-item statistics (:func:`validation.statistics.sigma_ratio_table`'s arrays) and the
same decision (:func:`validation.compare.family_rejections`,
:func:`validation.compare.decision`) as :func:`validation.compare.build_comparison`,
without the tables and notes; a test checks that both give the same verdict.
:func:`calibrate` repeats it over seeded campaigns and returns the rates with their
Clopper-Pearson intervals. ``benchmarks/bench_calibration.py`` prints the tables of
docs/validation.md.
"""

import numpy as np
import pandas as pd
from scipy import signal, stats

from validation import statistics as st
from validation.compare import HISTORY_SHARE, decision, family_rejections

__all__ = ["CONDITIONS", "output_correlation", "synthetic_campaign", "campaign_verdict",
           "calibrate"]

#: name -> (mismatch factor on one checkpoint item, or 1, and the sample distribution)
CONDITIONS = {
    "agree": (1.0, "gauss"),
    "edge_high": (1.10, "gauss"),
    "edge_low": (0.90, "gauss"),
    "over_15": (1.15, "gauss"),
    "under_15": (0.85, "gauss"),
    "over_30": (1.30, "gauss"),
    "under_30": (0.70, "gauss"),
    "agree_t8": (1.0, "t8"),
}


def output_correlation(C=6, seed=0):
    """A fixed, strongly correlated C x C correlation matrix (a rank-3 factor plus a
    small diagonal: position and velocity errors along one axis correlate at up to 0.9)."""
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((C, 3))
    S = A @ A.T + 0.15 * np.eye(C)
    d = np.sqrt(np.diag(S))
    return S / np.outer(d, d)


def _innovations(rng, shape, dist):
    if dist == "gauss":
        return rng.standard_normal(shape)
    if dist == "t8":  # Student t with 8 dof scaled to unit variance: excess kurtosis 1.5
        return rng.standard_t(8, size=shape) / np.sqrt(8.0 / 6.0)
    raise ValueError(f"unknown sample distribution {dist!r}; known: gauss, t8")


def synthetic_campaign(rng, N, T=300, C=6, rho=0.98, factor=1.0, item=(0, 1), window=5,
                       dist="gauss", corr=None):
    """One synthetic campaign.

    Parameters
    ----------
    rng : numpy.random.Generator
        Seeded generator.
    N, T, C : int
        Runs, output times, headline outputs.
    rho : float
        Correlation between neighbouring output times (AR(1)), in [0, 1).
    factor : float
        True sigma ratio imposed on output ``item[0]`` within ``window`` output times of
        checkpoint ``item[1]`` (0, 1, 2).
    dist : {"gauss", "t8"}
        Distribution of the AR(1) innovations (``t8``: heavier tails).
    corr : ndarray (C, C), optional
        Correlation between outputs; default :func:`output_correlation`.

    Returns
    -------
    E : ndarray (N, T, C)
        Samples, zero mean.
    sigma : ndarray (T, C)
        The sigmas they were drawn with (before the mismatch): LinCov's, by construction.
    cp_index : tuple of 3 int
        Output-time indices of the three checkpoints (a quarter, a half and the end).
    """
    if not 0.0 <= rho < 1.0:
        raise ValueError(f"rho must lie in [0, 1), got {rho}")
    corr = output_correlation(C) if corr is None else np.asarray(corr, dtype=float)
    L = np.linalg.cholesky(corr)
    W = _innovations(rng, (N, T, C), dist) @ L.T            # correlated across outputs
    W[:, 1:] *= np.sqrt(1.0 - rho * rho)                      # stationary AR(1) in time
    Z = signal.lfilter([1.0], [1.0, -rho], W, axis=1)
    X = np.ascontiguousarray(np.transpose(Z, (0, 2, 1)))     # output-major (N, C, T)
    t = np.linspace(0.0, 1.0, T)
    sigma = (1.0 + 0.5 * np.cos(3.0 * t))[:, None] * np.linspace(1.0, 3.0, C)[None, :]
    X *= sigma.T[None]
    cp_index = (T // 4, T // 2, T - 1)
    if factor != 1.0:
        j = cp_index[item[1]]
        X[:, item[0], max(0, j - window):j + window + 1] *= factor
    return np.transpose(X, (0, 2, 1)), sigma, cp_index


def campaign_verdict(E, sigma, cp_index, alpha=0.05, tol=0.10, about_zero=True,
                     history_share=HISTORY_SHARE, kurtosis_threshold=1.0):
    """The verdict of :func:`validation.compare.build_comparison` on one campaign
    ``E`` (N, T, C) with LinCov sigmas ``sigma`` (T, C), every output headline and the
    checkpoints at the output-time indices ``cp_index``."""
    N, T, C = E.shape
    flat = np.transpose(E, (0, 2, 1)).reshape(N, C * T)  # output-major, as the table
    a = st._ratio_arrays(flat, sigma.T.reshape(C * T), about_zero, alpha, tol,
                         kurtosis_threshold, 0, None)
    at_cp = np.zeros(T, dtype=bool)
    at_cp[list(cp_index)] = True
    family = np.where(np.tile(at_cp, C), "checkpoint", "history")
    failed, _ = family_rejections(a["p_outside"], family, alpha, history_share)
    cp_equiv = bool(np.all(a["equivalent"][family == "checkpoint"]))
    min_runs = st.min_runs_for_equivalence(alpha, tol, about_zero)
    return decision(bool(failed.any()), cp_equiv, N, min_runs)


def _interval(k, n, conf=0.95):
    lo = 0.0 if k == 0 else float(stats.beta.ppf((1 - conf) / 2, k, n - k + 1))
    hi = 1.0 if k == n else float(stats.beta.ppf(1 - (1 - conf) / 2, k + 1, n - k))
    return lo, hi


def calibrate(runs=(10, 20, 50, 100, 200, 500, 1000, 5000), campaigns=200,
              conditions=tuple(CONDITIONS), seed=2027, T=300, rho=0.98, alpha=0.05,
              tol=0.10, history_share=HISTORY_SHARE):
    """Verdict rates over seeded synthetic campaigns.

    Campaign ``i`` of condition ``c`` at ``N`` draws from child ``(c, N, i)`` of
    ``SeedSequence(seed)``: any cell can be recomputed alone. The mismatched item cycles
    over the outputs and checkpoints with ``i``.

    Returns
    -------
    pandas.DataFrame
        One row per (condition, N): ``factor``, ``dist``, ``campaigns``, counts and rates
        of ``disagree``, ``agree`` and ``inconclusive``, and 95 % Clopper-Pearson
        intervals of the disagree and agree rates.
    """
    rows = []
    C = 6
    names = list(CONDITIONS)
    for cname in conditions:
        factor, dist = CONDITIONS[cname]
        for N in runs:
            counts = {"disagree": 0, "agree": 0, "inconclusive": 0}
            for i in range(int(campaigns)):
                ss = np.random.SeedSequence([int(seed), names.index(cname), int(N), i])
                rng = np.random.default_rng(ss)
                E, sigma, cp = synthetic_campaign(rng, int(N), T, C, rho, factor,
                                                  item=(i % C, (i // C) % 3), dist=dist)
                counts[campaign_verdict(E, sigma, cp, alpha, tol, True, history_share)] += 1
            n = int(campaigns)
            row = {"condition": cname, "factor": factor, "dist": dist, "runs": int(N),
                   "campaigns": n}
            for v, k in counts.items():
                row[v] = k
                row[f"{v}_rate"] = k / n
            row["disagree_lo"], row["disagree_hi"] = _interval(counts["disagree"], n)
            row["agree_lo"], row["agree_hi"] = _interval(counts["agree"], n)
            rows.append(row)
    return pd.DataFrame(rows)
