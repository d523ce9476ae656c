"""What drives the landing error: the deorbit draws most correlated, across the runs, with
the landing navigation error and the landing dispersion.

Each run's deorbit draws (:mod:`validation.dispersions`: the initial dispersion and the
sensor, actuator and environment parameters) against its navigation position error and
its position dispersion at landing, both in LVLH (downrange, crosstrack, altitude).
Spearman's rank correlation of every draw with each signed component (a symmetric driver,
a bias as likely positive as negative, leaves the *norm* of the error uncorrelated with
it; the component it pushes shows it), the largest in absolute value per quantity. With N
runs, a correlation of independent quantities scatters about zero with a standard
deviation of about ``1/sqrt(N - 1)``: below :func:`noise_level` ``2/sqrt(N)`` it is noise,
and among the 84 x 3 correlations of a quantity a few pass that level by chance. A draw is
**shown** to drive the error only above :func:`family_level`, the level that no
correlation of independent quantities passes, among all those computed, with more than
5 % probability (Bonferroni over the draws, both quantities and the three components).

:func:`landing_drivers` reads the campaign's ``dispersions.parquet`` (checked against the
sha256 its ``summary.json`` records), writes it into the report folder with the landing
errors beside the draws, and returns the report's "What drives the landing error" section
(:func:`drivers_sections`) and figure (:func:`drivers_figure`).
"""

import json
import os
from dataclasses import dataclass

import numpy as np
import pandas as pd
from matplotlib.figure import Figure
from scipy import stats

from validation.campaign import DISPERSIONS, SUMMARY, CampaignError
from validation.dispersions import DRAW_COLUMNS, read_dispersions, write_frame

#: parameters shown, at most
TOP = 10
#: the worst runs (largest landing navigation position error) whose draws are shown
WORST = 3
#: stem of the figure file (``.png``, ``.svg`` or ``.pdf``)
FIGURE = "landing_drivers"
_AXES = ("downrange", "crosstrack", "altitude")
#: the landing columns added beside the draws in the report folder's dispersions.parquet
LANDING_COLUMNS = tuple(f"landing_nav_pos_{a}_m" for a in _AXES) + ("landing_nav_pos_error_m",) \
    + tuple(f"landing_disp_pos_{a}_m" for a in _AXES) + ("landing_disp_pos_m",)


def noise_level(n):
    """``2 / sqrt(n)``: the correlation of ``n`` pairs of independent values stays below it
    in absolute value about 95 % of the time."""
    return 2.0 / np.sqrt(n)


def family_level(n, tests, alpha=0.05):
    """``z_(1 - alpha / (2 tests)) / sqrt(n - 1)``: the |rho| that one of ``tests``
    correlations of independent quantities over ``n`` runs passes with probability at most
    ``alpha`` (Bonferroni; rho is about normal with variance 1/(n - 1) under independence)."""
    if n < 3 or tests < 1:
        return float("inf")
    return float(stats.norm.ppf(1.0 - alpha / (2.0 * tests)) / np.sqrt(n - 1.0))


def _ranks(x):
    return stats.rankdata(x, axis=0)


def spearman(x, y):
    """Spearman rank correlations (P, Q) of the columns of ``x`` (N, P) with those of
    ``y`` (N, Q) (ties take their mean rank; a constant column gives NaN)."""
    rx, ry = _ranks(np.asarray(x, dtype=float)), _ranks(np.asarray(y, dtype=float))
    rx = rx - rx.mean(axis=0)
    ry = ry - ry.mean(axis=0)
    sx, sy = np.sqrt((rx * rx).sum(axis=0)), np.sqrt((ry * ry).sum(axis=0))
    with np.errstate(invalid="ignore", divide="ignore"):
        return (rx.T @ ry) / np.outer(sx, sy)


@dataclass(frozen=True, eq=False)
class Drivers:
    """The drivers of the landing error over ``n`` runs.

    ``table``: a DataFrame of the :data:`TOP` draws by the larger |rho| of the two
    quantities: ``parameter``, ``unit``, ``rho_nav`` / ``axis_nav`` (the component of the
    landing navigation error it correlates most with), ``rho_disp`` / ``axis_disp`` (the
    same for the dispersion), ``sigma`` (its 1-sigma in the scenario) and, per worst run,
    its value there. ``worst``: those runs (index, landing navigation error norm, m).
    ``draws``, ``nav``, ``disp``: the samples behind it, for the figure.
    """

    n: int
    table: object
    worst: list
    draws: object
    nav: np.ndarray
    disp: np.ndarray
    runs: np.ndarray
    #: correlations computed: varying draws x 2 quantities x 3 components
    tests: int = 1

    @property
    def threshold(self):
        return float(noise_level(self.n))

    @property
    def shown(self):
        """:func:`family_level` of the campaign's correlations."""
        return family_level(self.n, self.tests)


def drivers(draws, runs, nav, disp, units=None, sigmas=None, top=TOP, worst=WORST):
    """The :class:`Drivers` of the landing error.

    ``draws``: DataFrame (N rows, one per run of ``runs`` in that order) of the draws;
    ``nav``, ``disp``: (N, 3) landing navigation position error and dispersion, LVLH (m);
    ``units``, ``sigmas``: ``{column: unit}``, ``{column: 1-sigma}``. Draws that do not
    vary over the runs (a source switched off) are left out.
    """
    nav, disp = np.asarray(nav, dtype=float), np.asarray(disp, dtype=float)
    runs = np.asarray(runs, dtype=int)
    if not (len(draws) == runs.size == nav.shape[0] == disp.shape[0]):
        raise ValueError(f"drivers: {len(draws)} draws, {runs.size} runs, {nav.shape[0]} "
                         f"landing errors, {disp.shape[0]} dispersions: one each per run")
    x = draws.to_numpy(dtype=float)
    keep = np.zeros(x.shape[1], dtype=bool)
    if len(x):
        keep = np.all(np.isfinite(x), axis=0) & (np.ptp(x, axis=0) > 0)
    names = list(draws.columns[keep])
    x = x[:, keep]
    rn, rd = spearman(x, nav), spearman(x, disp)
    kn = np.argmax(np.abs(np.nan_to_num(rn)), axis=1)
    kd = np.argmax(np.abs(np.nan_to_num(rd)), axis=1)
    rows = pd.DataFrame({
        "parameter": names,
        "unit": [(units or {}).get(c, "") for c in names],
        "rho_nav": [rn[i, k] for i, k in enumerate(kn)],
        "axis_nav": [_AXES[k] for k in kn],
        "rho_disp": [rd[i, k] for i, k in enumerate(kd)],
        "axis_disp": [_AXES[k] for k in kd],
        "sigma": [(sigmas or {}).get(c, np.nan) for c in names]})
    score = np.maximum(np.abs(rows["rho_nav"]), np.abs(rows["rho_disp"])).fillna(0.0)
    rows = rows.assign(score=score).sort_values("score", ascending=False, kind="stable")
    rows = rows.head(top).drop(columns="score").reset_index(drop=True)
    norm = np.linalg.norm(nav, axis=1)
    order = np.argsort(-norm, kind="stable")[:worst]
    worst_runs = [(int(runs[i]), float(norm[i])) for i in order]
    for (run, _), i in zip(worst_runs, order):
        rows[f"run {run}"] = [float(draws.iloc[i][c]) for c in rows["parameter"]]
    return Drivers(n=int(runs.size), table=rows, worst=worst_runs,
                   draws=draws[list(rows["parameter"])], nav=nav, disp=disp, runs=runs,
                   tests=6 * len(names))


def _cell(value, sigma):
    z = value / sigma if np.isfinite(sigma) and sigma > 0 else np.nan
    return f"{value:.3g}" + ("" if not np.isfinite(z) else f" ({z:+.1f} sigma)")


def drivers_sections(d, t_landing=None, figure=FIGURE):
    """The report items (:func:`validation.report.write_report` ``extra_sections``) of the
    :class:`Drivers` ``d``: the "What drives the landing error" section, its table and
    the figure ``figure``."""
    at = "at landing" if t_landing is None else f"at landing (t = {t_landing:g} s)"
    out = [("h2", "What drives the landing error")]
    if d.n < 3 or not len(d.table):
        return out + [("p", f"{d.n} runs with varying draws: too few to correlate.")]
    worst = ", ".join(f"run {r} ({e:.4g} m)" for r, e in d.worst)
    out += [
        ("p", f"The deorbit draws (initial dispersion, sensor, actuator and environment "
              f"parameters; all of them per run in dispersions.parquet) most correlated "
              f"across the {d.n} runs with the navigation position error and the position "
              f"dispersion {at}. Correlation: Spearman's rank correlation rho of the draw "
              "with each LVLH component of the quantity, the largest |rho| shown with its "
              "component (a bias as likely positive as negative leaves the error's norm "
              "uncorrelated; the component it pushes shows it). Ranked by the larger |rho| "
              "of the two quantities."),
        ("list", [f"noise level: with N = {d.n} runs, |rho| below 2/sqrt(N) = "
                  f"{d.threshold:.2f} is indistinguishable from no correlation (the standard "
                  "deviation of rho is about 1/sqrt(N)); of the 84 x 3 correlations per "
                  "quantity a few pass it by chance",
                  f"shown: |rho| above {d.shown:.2f}, the level that none of the {d.tests} "
                  "correlations computed passes by chance with more than 5 % probability "
                  "(Bonferroni); between the two levels a draw is a candidate that wants "
                  "more runs",
                  f"worst runs (largest landing navigation position error): {worst}; their "
                  "values of each draw, with the draw in sigmas of the scenario's "
                  "1-sigma"]),
        ("table", (("rank", "draw", "unit", "rho nav error", "rho dispersion", "1-sigma",
                    *[f"run {r}" for r, _ in d.worst]),
                   [[k + 1, r["parameter"], r["unit"] or "1",
                     _rho_text(r["rho_nav"], r["axis_nav"], d.threshold, d.shown),
                     _rho_text(r["rho_disp"], r["axis_disp"], d.threshold, d.shown),
                     f"{r['sigma']:.3g}",
                     *[_cell(r[f"run {run}"], r["sigma"]) for run, _ in d.worst]]
                    for k, r in d.table.iterrows()])),
        ("figure", figure)]
    return out


def _rho_text(rho, axis, threshold, shown=float("inf")):
    flag = (", shown" if abs(rho) >= shown else "" if abs(rho) >= threshold else ", noise")
    return f"{rho:+.2f} ({axis}{flag})"


def drivers_figure(d):
    """Bars of the drivers' rho (navigation error and dispersion) with the noise band,
    and the landing navigation error against the first driver, the worst runs marked."""
    fig = Figure(figsize=(12, 4.8))
    ax, sc = fig.subplots(1, 2, gridspec_kw={"width_ratios": [3, 2]})
    fig.subplots_adjust(left=0.25, right=0.98, bottom=0.2, top=0.9, wspace=0.3)
    t = d.table.iloc[::-1]  # the first at the top
    y = np.arange(len(t))
    ax.barh(y + 0.2, t["rho_nav"], 0.4, color="tab:blue", label="landing navigation error")
    ax.barh(y - 0.2, t["rho_disp"], 0.4, color="tab:orange", label="landing dispersion")
    ax.axvspan(-d.threshold, d.threshold, color="0.85", zorder=0,
               label=f"noise: |rho| < 2/sqrt(N) = {d.threshold:.2f}")
    ax.axvline(0.0, color="k", lw=0.6)
    if np.isfinite(d.shown) and d.shown < 1.0:
        for s in (-d.shown, d.shown):
            ax.axvline(s, color="0.3", lw=0.8, ls="--",
                       label=f"shown: |rho| > {d.shown:.2f} (family 5 %)" if s > 0 else None)
    ax.set_yticks(y)
    ax.set_yticklabels(t["parameter"], fontsize=7)
    ax.set_xlim(-1, 1)
    ax.set_xlabel("Spearman rho with the component most correlated")
    ax.set_title(f"what drives the landing error ({d.n} runs)", fontsize=10)
    ax.grid(alpha=0.3, axis="x")
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.13), ncol=3,
              frameon=False)
    if len(d.table):
        first = d.table.iloc[0]  # against the quantity it correlates with most
        q = "nav" if abs(first["rho_nav"]) >= abs(first["rho_disp"]) else "disp"
        what = {"nav": "landing navigation error", "disp": "landing dispersion"}[q]
        k = _AXES.index(first[f"axis_{q}"])
        y = (d.nav if q == "nav" else d.disp)[:, k]
        x = d.draws[first["parameter"]].to_numpy()
        sc.plot(x, y, ".", ms=4, color="0.35", label="runs")
        bad = np.isin(d.runs, [r for r, _ in d.worst])
        sc.plot(x[bad], y[bad], "o", mfc="none", color="tab:red", ms=8,
                label="worst runs (navigation error)")
        sc.set_xlabel(first["parameter"])  # the unit ends the name
        sc.set_ylabel(f"{what}, {first[f'axis_{q}']} (m)")
        sc.set_title(f"first driver: rho = {first[f'rho_{q}']:+.2f}", fontsize=10)
        sc.grid(alpha=0.3)
        sc.legend(fontsize=7)
    return fig


def landing_drivers(mc_dir, out_dir, runs, nav, disp, t_landing=None):
    """The drivers of the campaign in ``mc_dir`` for the compared ``runs`` with their
    landing navigation position error ``nav`` and dispersion ``disp`` ((N, 3), LVLH, m).

    Reads the campaign's dispersions.parquet (checked against the sha256 its summary
    records), writes it into ``out_dir`` with :data:`LANDING_COLUMNS` beside the draws
    (NaN for the runs not compared) and returns ``(sections, figures, path)`` for
    :func:`validation.report.write_report` (``extra_sections``, ``figures``); None when the
    campaign records no dispersions file. A file that fails its sha256 check is named in
    the section instead (no figure, no file written).
    """
    try:
        with open(os.path.join(mc_dir, SUMMARY)) as fh:
            entry = json.load(fh).get("dispersions")
    except (OSError, ValueError, AttributeError):
        entry = None
    if not isinstance(entry, dict) or not isinstance(entry.get("sha256"), str):
        return None
    source = os.path.join(mc_dir, DISPERSIONS)
    try:
        frame = read_dispersions(source, entry["sha256"])
    except CampaignError as exc:  # the verdict's report is written all the same
        return [("h2", "What drives the landing error"), ("p", f"not shown: {exc}")], [], None
    runs = np.asarray(runs, dtype=int)
    nav, disp = np.asarray(nav, dtype=float), np.asarray(disp, dtype=float)
    at = frame.set_index("run").index.get_indexer(runs)
    if np.any(at < 0):
        raise ValueError(f"{source} lacks compared runs {runs[at < 0][:5].tolist()}")
    landing = np.full((len(frame), len(LANDING_COLUMNS)), np.nan)
    landing[at] = np.column_stack([nav, np.linalg.norm(nav, axis=1),
                                   disp, np.linalg.norm(disp, axis=1)])
    for j, c in enumerate(LANDING_COLUMNS):
        frame[c] = landing[:, j]
    frame.attrs["units"] = dict(frame.attrs["units"], **{c: "m" for c in LANDING_COLUMNS})
    path = os.path.join(out_dir, DISPERSIONS)
    write_frame(path, frame)
    draws = frame.iloc[at][[n for n, _ in DRAW_COLUMNS]].reset_index(drop=True)
    d = drivers(draws, runs, nav, disp, frame.attrs["units"], frame.attrs["sigmas"])
    caption = ("what drives the landing error: Spearman rho of the draws with the landing "
               "navigation error and dispersion, the noise band, the first driver's scatter")
    return drivers_sections(d, t_landing), [(FIGURE, caption, drivers_figure(d))], path
