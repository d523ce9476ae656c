"""Filter residuals: each sensor's innovations in the Monte Carlo against LinCov.

The state NEES checks the navigation error against the onboard covariance; it cannot say
which sensor's update is mistuned. The innovations can. With the optional output group
``residuals`` (``--outputs ...,residuals``), every run records at each scheduled update
the innovation ``nu = z - z_hat``, the onboard innovation covariance
``S = H P H^T + R_filter`` before the update and the NIS ``nu^T S^-1 nu``
(:data:`truth_sim.simulator.RESIDUAL_COLUMNS`). LinCov predicts, at the same update,

* the true innovation covariance ``S_true = H_aug C H_aug^T + R_true``: the measurement's
  truth and navigation partials (``H_aug = [H_truth, -H_nav]``) applied to the augmented
  covariance ``C`` of truth dispersion and navigation dispersion, plus the true noise;
* the onboard one, ``S_hat = H_nav P_hat H_nav^T + R_filter``;
* hence the mean NIS the filter should see, ``tr(S_hat^-1 S_true)``: ``m`` (the rows)
  when the filter's models are the truth's, more when the filter is optimistic.

Per sensor and update (N runs), this module gives:

``innovation ratio``
    ``sqrt(mean_i nu_ia^2 / S_true_aa)`` per row ``a``: the Monte Carlo's innovation
    spread (about zero, N degrees of freedom) over LinCov's. For Gaussian innovations
    with LinCov right, ``N ratio^2`` is chi-square with N degrees of freedom; its 95 %
    band is drawn and the share of (update, row) pairs inside it reported (about 95 %
    expected).
``NIS``
    the run average of each run's NIS (against its own onboard ``S``), divided by ``m``.
    For a consistent filter ``N m NIS_bar`` is chi-square with ``N m`` degrees of freedom;
    the 95 % band of one update is given. The sensor's time average over its updates
    varies no more than one update's average (its updates are positively correlated at
    most fully), so the band is conservative for it; the statement compares the time
    average with that band and names the direction (``NIS high``: the onboard ``S`` is
    too small for the innovations, the filter is optimistic at this sensor).
``onboard S ratio``
    ``sqrt(mean_i S_i,aa / S_hat_aa)``: the runs' own onboard ``S`` over LinCov's (one
    when the EKF's covariance follows LinCov's onboard covariance).

The statements are informative, like the NEES band: they do not enter the verdict.
"""

from dataclasses import dataclass

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from flight_sw.schedule import MEAS_DIM, MEAS_UNIT, SENSORS
from validation.campaign import CampaignError, read_residuals, residual_files
from validation.statistics import equality_band

__all__ = ["InnovationRecorder", "ResidualMoments", "ResidualCheck", "check_residuals",
           "campaign_moments"]

_MAX = max(MEAS_DIM)
#: (a, b) of each upper-triangle column ``s_ab`` of RESIDUAL_COLUMNS, in order
_UPPER = [(a, b) for a in range(_MAX) for b in range(a, _MAX)]


class InnovationRecorder:
    """LinCov's ``on_update`` hook (:func:`lincov.engine.propagate_covariances`): records
    ``S_true`` and ``S_hat`` (n_meas, 3, 3, NaN-padded) of every update by its index in
    the schedule."""

    def __init__(self, n_meas):
        self.s_true = np.full((n_meas, _MAX, _MAX), np.nan)
        self.s_hat = np.full((n_meas, _MAX, _MAX), np.nan)

    def __call__(self, tick, m, c, p_hat, index):
        k = m.h_aug.shape[0]
        self.s_true[index, :k, :k] = m.h_aug @ c @ m.h_aug.T + m.r_truth
        self.s_hat[index, :k, :k] = m.h_nav @ p_hat @ m.h_nav.T + m.r_filter


@dataclass
class ResidualMoments:
    """Sums over a campaign's runs, per scheduled update: ``count`` (finite updates),
    ``nu2`` (sum of ``nu nu^T``, (n, 3, 3)), ``s`` (sum of the onboard ``S``) and ``nis``
    (sum of the NIS), with the updates' ``t`` (s) and ``sensor`` codes."""

    t: np.ndarray
    sensor: np.ndarray
    count: np.ndarray
    nu2: np.ndarray
    s: np.ndarray
    nis: np.ndarray
    runs: int

    @classmethod
    def empty(cls, t, sensor):
        n = len(t)
        return cls(np.asarray(t, dtype=float), np.asarray(sensor, dtype=np.int64),
                   np.zeros(n, dtype=np.int64), np.zeros((n, _MAX, _MAX)),
                   np.zeros((n, _MAX, _MAX)), np.zeros(n), 0)

    def add(self, table):
        """Fold one run's residual rows (RESIDUAL_COLUMNS as a dict of arrays or a
        DataFrame-like with a ``meas`` column) into the sums."""
        meas = np.asarray(table["meas"], dtype=np.int64)
        nis = np.asarray(table["nis"], dtype=float)
        ok = np.isfinite(nis)
        meas, nis = meas[ok], nis[ok]
        nu = np.stack([np.asarray(table[f"nu_{a}"], dtype=float)[ok] for a in range(_MAX)], 1)
        s = np.zeros((meas.size, _MAX, _MAX))
        for a, b in _UPPER:
            v = np.asarray(table[f"s_{a}{b}"], dtype=float)[ok]
            s[:, a, b] = v
            s[:, b, a] = v
        nu = np.where(np.isfinite(nu), nu, 0.0)
        s = np.where(np.isfinite(s), s, 0.0)
        np.add.at(self.count, meas, 1)
        np.add.at(self.nis, meas, nis)
        np.add.at(self.nu2, meas, nu[:, :, None] * nu[:, None, :])
        np.add.at(self.s, meas, s)
        self.runs += 1


def campaign_moments(mc_dir, t, sensor):
    """:class:`ResidualMoments` of the campaign in ``mc_dir`` (its runs' residual files,
    each checked against the sha256 of its run record before it is read); ``t`` and
    ``sensor``: the schedule's updates (times in s, codes)."""
    files = residual_files(mc_dir)
    if not files:
        raise CampaignError(f"{mc_dir}: no run holds filter residuals (fly the campaign with "
                            "--outputs ...,residuals)")
    mom = ResidualMoments.empty(t, sensor)
    for _, path, sha in files:
        tab = read_residuals(path, sha)
        meas = tab.column("meas").to_numpy()
        if meas.size and meas.max() >= len(t):
            raise CampaignError(f"{path}: update index {int(meas.max())} beyond the schedule's "
                                f"{len(t)} updates (another scenario's file)")
        mom.add({c: tab.column(c).to_numpy() for c in tab.column_names})
    return mom


def _ratio_band(n, alpha):
    """Band of ``sqrt(chi2(n) / n)`` at two-sided level ``alpha``: the sigma ratio's
    equality band about zero (:func:`validation.statistics.equality_band`)."""
    return equality_band(n, alpha, about_zero=True)


def _nis_band(n, m, alpha):
    """Band of ``chi2(n m) / (n m)`` at two-sided level ``alpha``: the square of the
    ratio band with ``n m`` degrees of freedom."""
    lo, hi = equality_band(n * m, alpha, about_zero=True)
    return lo * lo, hi * hi


@dataclass
class ResidualCheck:
    """The residual check of a campaign: ``per_update`` (one row per update flown by
    every run: ``meas``, ``t``, ``sensor``, ``runs``, ``ratio_0..2``, ``s_ratio_0..2``,
    ``nis`` and ``nis_lincov`` per row, ``nis_lo`` / ``nis_hi``), ``table`` (one row per
    sensor, :func:`check_residuals`), ``runs`` and ``alpha``."""

    per_update: pd.DataFrame
    table: pd.DataFrame
    runs: int
    alpha: float

    def to_json(self):
        """``{"runs", "alpha", "sensors": {name: {...}}}`` (plain types, NaN -> None)."""
        def plain(v):
            if isinstance(v, (np.integer,)):
                return int(v)
            if isinstance(v, (float, np.floating)):
                return None if not np.isfinite(v) else float(v)
            return v

        return {"runs": int(self.runs), "alpha": float(self.alpha),
                "sensors": {r["sensor"]: {k: plain(v) for k, v in r.items() if k != "sensor"}
                            for r in self.table.to_dict(orient="records")}}


def check_residuals(mom, recorder, alpha=0.05):
    """Compare the Monte Carlo's residual sums ``mom`` (:class:`ResidualMoments`) with
    LinCov's ``recorder`` (:class:`InnovationRecorder`) on the updates every run flew.

    The per-sensor table: ``sensor``, ``rows``, ``unit``, ``updates``, ``runs``,
    ``ratio_median``, ``ratio_p05``, ``ratio_p95`` (over updates and rows), ``inside``
    (share of (update, row) pairs in the ratio's 95 % band), ``s_ratio_median``,
    ``nis_mc`` and ``nis_lincov`` (time averages of NIS / m), ``nis_lo`` / ``nis_hi``
    (one update's band) and ``statement``.
    """
    n_runs = int(mom.runs)
    if n_runs < 2:
        raise ValueError(f"the residual check needs at least 2 runs, got {n_runs}")
    full = (mom.count == n_runs) & np.isfinite(recorder.s_true[:, 0, 0])
    rows, summary = [], []
    lo_r, hi_r = _ratio_band(n_runs, alpha)
    for code, name in enumerate(SENSORS):
        idx = np.nonzero(full & (mom.sensor == code))[0]
        if idx.size == 0:
            continue
        m = MEAS_DIM[code]
        d = np.arange(m)
        st = recorder.s_true[idx][:, d, d]
        sh = recorder.s_hat[idx][:, d, d]
        m2 = mom.nu2[idx][:, d, d] / n_runs
        s_mc = mom.s[idx][:, d, d] / n_runs
        ratio = np.sqrt(m2 / st)
        s_ratio = np.sqrt(s_mc / sh)
        nis = mom.nis[idx] / n_runs / m
        s_true = recorder.s_true[idx][:, :m, :m]
        s_hat = recorder.s_hat[idx][:, :m, :m]
        nis_lc = np.trace(np.linalg.solve(s_hat, s_true), axis1=1, axis2=2) / m
        nis_lo, nis_hi = _nis_band(n_runs, m, alpha)
        frame = pd.DataFrame({"meas": idx, "t": mom.t[idx], "sensor": name, "runs": n_runs,
                              "nis": nis, "nis_lincov": nis_lc, "nis_lo": nis_lo,
                              "nis_hi": nis_hi})
        for a in range(_MAX):
            frame[f"ratio_{a}"] = ratio[:, a] if a < m else np.nan
            frame[f"s_ratio_{a}"] = s_ratio[:, a] if a < m else np.nan
        rows.append(frame)
        nis_mc, nis_lc_mean = float(np.mean(nis)), float(np.mean(nis_lc))
        summary.append({
            "sensor": name, "rows": m, "unit": MEAS_UNIT[code], "updates": int(idx.size),
            "runs": n_runs, "ratio_median": float(np.median(ratio)),
            "ratio_p05": float(np.percentile(ratio, 5)),
            "ratio_p95": float(np.percentile(ratio, 95)),
            "inside": float(np.mean((ratio >= lo_r) & (ratio <= hi_r))),
            "ratio_lo": lo_r, "ratio_hi": hi_r,
            "s_ratio_median": float(np.median(s_ratio)),
            "nis_mc": nis_mc, "nis_lincov": nis_lc_mean, "nis_lo": nis_lo, "nis_hi": nis_hi,
            "statement": _statement(nis_mc, nis_lc_mean, nis_lo, nis_hi)})
    per_update = (pd.concat(rows, ignore_index=True).sort_values("meas", ignore_index=True)
                  if rows else pd.DataFrame())
    return ResidualCheck(per_update, pd.DataFrame(summary), n_runs, alpha)


def _side(v, lo, hi):
    return "high" if v > hi else "low" if v < lo else "in"


def _statement(nis_mc, nis_lc, lo, hi):
    mc, lc = _side(nis_mc, lo, hi), _side(nis_lc, lo, hi)
    what = {"in": "NIS consistent with the onboard S",
            "high": "NIS high: the onboard S is too small for the innovations (filter "
                    "optimistic at this sensor)",
            "low": "NIS low: the onboard S is too large for the innovations (filter "
                   "pessimistic at this sensor)"}[mc]
    if lc == mc:
        return what + "; LinCov predicts the same"
    return what + f"; LinCov predicts {'consistent' if lc == 'in' else 'NIS ' + lc}"


# --------------------------------------------------------------------------- report
def sections(check):
    """The report's "Filter residuals" section, as the (kind, payload) pairs of
    :mod:`validation.report`."""
    t = check.table
    header = ("sensor", "rows", "updates", "innovation ratio MC/LinCov: median [5 %, 95 %]",
              "in 95 % band", "onboard S ratio", "NIS/m MC", "NIS/m LinCov",
              "NIS/m band (one update)", "statement")
    body = [[r.sensor, r.rows, r.updates,
             f"{r.ratio_median:.3f} [{r.ratio_p05:.3f}, {r.ratio_p95:.3f}]",
             f"{100 * r.inside:.1f} %", f"{r.s_ratio_median:.3f}", f"{r.nis_mc:.3f}",
             f"{r.nis_lincov:.3f}", f"[{r.nis_lo:.3f}, {r.nis_hi:.3f}]", r.statement]
            for r in t.itertuples()]
    return [("h2", "Filter residuals"),
            ("p", f"Per sensor, over the updates all {check.runs} runs flew: the innovations' "
                  "spread (about zero) over LinCov's true innovation covariance H_aug C H_aug^T "
                  "+ R (innovation ratio; for Gaussian innovations with LinCov right, "
                  f"{100 * (1 - check.alpha):.0f} % of the (update, row) pairs fall in the "
                  "band of sqrt(chi2(N)/N)), the runs' onboard S over LinCov's, and the run-"
                  "averaged NIS against each run's onboard S, divided by the rows m (1 for a "
                  "consistent filter), beside LinCov's prediction tr(S_hat^-1 S_true)/m. "
                  "The NIS band is that of one update's average; for the time average it is "
                  "conservative. Informative: not part of the verdict."),
            ("table", (header, body))]


def figure(check):
    """Innovation ratio (left) and NIS / m (right) against time, one row per sensor."""
    t = check.table
    n = len(t)
    height = 3.0 * n + 0.4
    fig = Figure(figsize=(12, height))
    axes = fig.subplots(n, 2, squeeze=False)
    fig.subplots_adjust(left=0.07, right=0.98, top=1 - 0.3 / height, bottom=0.75 / height,
                        hspace=0.8, wspace=0.18)
    pu = check.per_update
    legend = dict(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.3), frameon=False)
    for i, r in enumerate(t.itertuples()):
        f = pu[pu["sensor"] == r.sensor]
        ax = axes[i, 0]
        for a in range(r.rows):
            ax.plot(f["t"], f[f"ratio_{a}"], ".", ms=2.5, label=f"row {a}")
        ax.axhspan(r.ratio_lo, r.ratio_hi, color="0.85", zorder=0,
                   label=f"{100 * (1 - check.alpha):.0f} % band")
        ax.axhline(1.0, color="k", lw=0.8)
        ax.set_title(f"{r.sensor}: innovation sigma, MC / LinCov", fontsize=9)
        ax.set_ylabel("ratio")
        ax.legend(ncol=r.rows + 1, **legend)
        ax = axes[i, 1]
        ax.plot(f["t"], f["nis"], ".", ms=2.5, color="C0", label="MC (run average)")
        ax.plot(f["t"], f["nis_lincov"], "-", lw=1.0, color="C3", label="LinCov prediction")
        ax.axhspan(r.nis_lo, r.nis_hi, color="0.85", zorder=0, label="band (one update)")
        ax.set_title(f"{r.sensor}: NIS / m", fontsize=9)
        ax.legend(ncol=3, **legend)
        for ax in axes[i]:
            ax.set_xlabel("time since deorbit (s)", fontsize=8, labelpad=1)
    return fig
