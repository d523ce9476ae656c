"""Reports of a Monte Carlo versus LinCov comparison.

:func:`write_report` writes into one directory:

* ``report.md`` and ``report.html`` -- verdict, reasons, provenance, checkpoint tables,
  failing items and plots; the HTML is self-contained (inline CSS, the figures embedded
  as base64 data URIs, no scripts, no external references);
* ``comparisons.csv`` -- the full table, one row per (output, time);
* ``summary.json`` -- :func:`summary_json` plus the provenance;
* ``errors_<output>.png`` for each headline output (per-run errors, LinCov +-3 sigma,
  Monte Carlo sample +-3 sigma), ``sigma_ratio.png`` (ratio against time with the
  equivalence band) and ``nees.png`` (when the comparison has a NEES series): each with
  the full flight on the left and the powered descent (time since PDI) on the right;
* with per-run samples: ``distribution_<checkpoint>.png`` (histogram of each headline
  output against the LinCov Gaussian, and its normal QQ plot in LinCov sigmas);
* with per-run position samples and the LinCov LVLH position covariances:
  ``scatter_<checkpoint>.png`` at PDI and landing (navigation error and dispersion,
  downrange-crosstrack and downrange-altitude, with the LinCov 3-sigma ellipse and the
  Monte Carlo sample 3-sigma ellipse);
* with :func:`validation.compare.worst_runs`: a "Worst runs" table (largest NEES,
  largest landing error) with the command that rebuilds each run.
* with a :class:`validation.residuals.ResidualCheck` (campaigns that keep the output
  group ``residuals``): a "Filter residuals" table per sensor, ``residuals.png`` (the
  innovation sigma ratio and the NIS against time) and ``residuals.csv`` (per update).

Every file is written atomically: to a temporary file in the same directory, then moved
into place with ``os.replace``. Figures are :class:`matplotlib.figure.Figure` objects
drawn on the Agg canvas (no pyplot state, no backend change), written as PNG (the
``.png`` names above) or, with ``figure_format``, as SVG or PDF files of the same names.
"""

import base64
import contextlib
import datetime as _dt
import html
import json
import platform
import re
from importlib import metadata
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from matplotlib.patches import Ellipse
from scipy import stats

from lunarnav.io import FIGURE_FORMATS, atomic_write_bytes, figure_bytes
from validation.compare import CHECKPOINTS, Comparison
from validation.residuals import figure as residual_figure
from validation.residuals import sections as residual_sections
from validation.tails import tail_lines
from validation.touchdown import sections as touchdown_sections

__all__ = ["write_report", "summary_json", "ellipse_axes", "draw_ellipse", "scatter_figure",
           "distribution_figure"]

#: at most this many runs are drawn in the per-run error plots
MAX_PLOTTED_RUNS = 50

#: provenance keys shown first, in this order
PROVENANCE_KEYS = ("root_seed", "scenario", "scenario_hash", "nominal", "code_hash", "runs",
                   "date", "versions")

_PACKAGES = ("lunarnav", "numpy", "scipy", "numba", "pandas", "matplotlib")
_UNITS = {"nav_pos": "m", "nav_vel": "m/s", "disp_pos": "m"}
#: position groups drawn in the scatter plots: name -> (title, output names dr, cr, alt)
SCATTER_GROUPS = {"nav_pos": ("navigation error", ("nav_pos_downrange", "nav_pos_crosstrack",
                                                   "nav_pos_altitude")),
                  "disp_pos": ("dispersion", ("disp_pos_downrange", "disp_pos_crosstrack",
                                              "disp_pos_altitude"))}
#: checkpoints of the scatter plots
SCATTER_CHECKPOINTS = ("pdi", "landing")


# ---------------------------------------------------------------------------- writing
def _atomic_write(path, data):
    """Write bytes to ``path`` through a temporary file in the same directory."""
    atomic_write_bytes(path, data)


def _safe_name(name):
    return re.sub(r"[^A-Za-z0-9_.-]", "_", str(name))


def _jsonable(x):
    """Plain-Python, JSON-safe copy (NaN and inf -> None)."""
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return [_jsonable(v) for v in x.tolist()]
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (int, np.integer)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        return float(x) if np.isfinite(x) else None
    if x is None or isinstance(x, str):
        return x
    return str(x)


# ------------------------------------------------------------------------- provenance
def _versions():
    out = {"python": platform.python_version()}
    for p in _PACKAGES:
        with contextlib.suppress(metadata.PackageNotFoundError):
            out[p] = metadata.version(p)
    return out


def _provenance(comparison, provenance):
    if not isinstance(provenance, dict):
        raise ValueError("provenance must be a dict (root_seed, scenario_hash, code_hash, ...)")
    prov = dict(provenance)
    if "runs" in prov and int(prov["runs"]) != comparison.runs:
        raise ValueError(f"provenance says {prov['runs']} runs but the comparison has "
                         f"{comparison.runs}")
    prov["runs"] = comparison.runs
    prov.setdefault("date", _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"))
    prov.setdefault("versions", _versions())
    ordered = {k: prov.get(k, "(not given)") for k in PROVENANCE_KEYS}
    ordered.update({k: v for k, v in prov.items() if k not in ordered})
    return ordered


def _prov_items(prov):
    """(key, text) pairs, dicts flattened to ``a=1, b=2``."""
    for k, v in prov.items():
        if isinstance(v, dict):
            v = ", ".join(f"{a}={b}" for a, b in v.items())
        yield k, str(v)


# ------------------------------------------------------------------------------ JSON
def summary_json(comparison, tails=None, requirement=None, residuals=None, touchdown=None):
    """Machine-readable summary of a comparison.

    Parameters
    ----------
    comparison : Comparison
    tails : pandas.DataFrame, optional
        :func:`validation.tails.tail_table`.
    requirement : dict, optional
        :func:`validation.tails.requirement`.
    residuals : validation.residuals.ResidualCheck, optional
        The filter residual check (campaigns with the output group ``residuals``).
    touchdown : (dict, pandas.DataFrame), optional
        The touchdown distribution and its table beside LinCov (:mod:`validation.touchdown`).

    Returns
    -------
    dict
        ``{"verdict", "runs", "failures" (headline items shown outside +-tol, family-wise),
        "comparisons", "equality_failures" (informative), "min_runs", "tolerance",
        "alpha", "rule", "power", "runs_to_decide", "reasons", "failing", "checkpoints":
        {name: {"time", "nav_position_ratio", "nav_velocity_ratio", "passed", "items":
        {output: {"ratio", "interval", "status", "p_outside"}}}}, "nees": {...} or None,
        "tails": [...] or None, "requirement": {...} or None, "residuals": {"runs",
        "alpha", "sensors": {sensor: {...}}} or None}``; plain Python types only
        (NaN -> None, infinite bounds -> None).
    """
    if not isinstance(comparison, Comparison):
        raise ValueError("summary_json needs a validation.compare.Comparison")
    cps = {}
    t = comparison.table
    for name, c in comparison.checkpoints.items():
        d = {"time": c.time, "time_requested": c.time_requested}
        d.update(c.group_ratios)
        d["passed"] = c.passed
        rows = t[t["headline"] & (t["time"] == c.time)].set_index("output")
        d["items"] = {o: {"ratio": c.ratios[o], "interval": list(c.intervals[o]),
                          "status": c.status[o],
                          "p_outside": float(rows.loc[o, "p_outside"])} for o in c.ratios}
        cps[name] = d
    nees = None
    if comparison.nees is not None:
        nees = {"times": len(comparison.nees), "outside": comparison.nees_outside}
    return _jsonable({
        "verdict": comparison.verdict,
        "runs": comparison.runs,
        "failures": comparison.failures,
        "comparisons": comparison.comparisons,
        "equality_failures": comparison.equality_failures,
        "min_runs": comparison.min_runs,
        "tolerance": comparison.settings["tol"],
        "alpha": comparison.settings["alpha"],
        "rule": comparison.rule,
        "power": comparison.power,
        "runs_to_decide": comparison.runs_to_decide,
        "reasons": list(comparison.reasons),
        "failing": [e for e in comparison.failing["evidence"]],
        "checkpoints": cps,
        "nees": nees,
        "tails": None if tails is None else tails.to_dict(orient="records"),
        "requirement": requirement,
        "residuals": None if residuals is None else residuals.to_json(),
        "touchdown": None if touchdown is None else dict(
            touchdown[0], lincov=touchdown[1].to_dict(orient="records")),
    })


# ----------------------------------------------------------------------------- plots
def _two_panel_figure(comparison, nrows, height):
    """Figure with, in each row, the full flight (left) and the powered descent (right,
    time since PDI); returns (fig, axes (nrows, 2), [(selection, t0, x label)] * 2)."""
    fig = Figure(figsize=(12, height * nrows))
    axes = fig.subplots(nrows, 2, squeeze=False, gridspec_kw={"width_ratios": [3, 2]})
    # fixed margins (tight_layout would draw the figure once more)
    fig.subplots_adjust(left=0.07, right=0.98, bottom=0.45 / (height * nrows) + 0.02,
                        top=1.0 - 0.35 / (height * nrows), wspace=0.18,
                        hspace=1.4 / height)
    t = comparison.times
    t_pdi = comparison.checkpoints["pdi"].time
    panels = [(np.ones(t.size, dtype=bool), 0.0, "time (s)"),
              (t >= t_pdi - 1e-9, t_pdi, "time since PDI (s)")]
    return fig, axes, panels


def _mark_checkpoints(ax, comparison, t0=0.0, lo=-np.inf):
    for name in CHECKPOINTS:
        c = comparison.checkpoints[name]
        if c.time < lo - 1e-9:
            continue
        ax.axvline(c.time - t0, color="0.5", lw=0.8, ls=":")
        ax.annotate(name, (c.time - t0, 1.0), xycoords=("data", "axes fraction"), rotation=90,
                    va="top", ha="right", fontsize=7, color="0.35")


def _unit(output):
    for prefix, unit in _UNITS.items():
        if output.startswith(prefix):
            return unit
    return "SI"


def _error_plot(comparison, output, runs):
    rows = comparison.series(output)
    t = rows["time"].to_numpy()
    s_lc = rows["sigma_lc"].to_numpy()
    s_mc = rows["sigma_mc"].to_numpy()
    mean = rows["mean"].to_numpy()
    fig, axes, panels = _two_panel_figure(comparison, 1, 4.2)
    n_drawn = 0
    if runs is not None:
        idx = np.unique(np.linspace(0, runs.shape[0] - 1, min(runs.shape[0], MAX_PLOTTED_RUNS))
                        .round().astype(int))
        n_drawn = idx.size
    for ax, (sel, t0, xlabel) in zip(axes[0], panels):
        x = t[sel] - t0
        if runs is not None:
            ax.plot(x, runs[idx][:, sel].T, color="0.55", lw=0.4, alpha=0.6)
        ax.plot(x, 3 * s_lc[sel], color="tab:red", lw=1.6, label="LinCov +-3 sigma")
        ax.plot(x, -3 * s_lc[sel], color="tab:red", lw=1.6)
        ax.plot(x, 3 * s_mc[sel], color="tab:blue", lw=1.2, ls="--", label="Monte Carlo +-3 sigma")
        ax.plot(x, -3 * s_mc[sel], color="tab:blue", lw=1.2, ls="--")
        ax.plot(x, mean[sel], color="tab:blue", lw=0.8, ls=":", label="Monte Carlo mean")
        _mark_checkpoints(ax, comparison, t0, lo=t[sel][0])
        ax.set_xlabel(xlabel)
        ax.set_ylabel(f"error ({_unit(output)})")
        ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=7, loc="lower left")
    title = f"{output}" + (f" ({n_drawn} of {comparison.runs} runs drawn)" if runs is not None
                           else "")
    axes[0, 0].set_title(title, fontsize=10)
    axes[0, 1].set_title("powered descent", fontsize=10)
    return fig


def _ratio_plot(comparison):
    groups = list(comparison.headline.items())
    fig, axes, panels = _two_panel_figure(comparison, len(groups), 4.0)
    # the legend goes below each row's axes, never over the data
    fig.subplots_adjust(hspace=0.6, bottom=0.8 / (4.0 * len(groups)) + 0.02)
    tol = comparison.settings["tol"]
    for k, (g, names) in enumerate(groups):
        for col, (sel, t0, xlabel) in enumerate(panels):
            ax = axes[k, col]
            band = None
            for n in names:
                rows = comparison.series(n)
                t = rows["time"].to_numpy()[sel]
                ax.plot(t - t0, rows["ratio"].to_numpy()[sel], lw=1.0, label=n)
                if band is None:
                    band = (t - t0, rows["equiv_lo"].to_numpy()[sel],
                            rows["equiv_hi"].to_numpy()[sel])
            x, lo, hi = band
            ax.fill_between(x, lo, hi, color="tab:green", alpha=0.15,
                            label=f"equivalence band ({names[0]})")
            ax.axhline(1 - tol, color="k", lw=0.8, ls="--")
            ax.axhline(1 + tol, color="k", lw=0.8, ls="--", label=f"1 +- {tol:g}")
            ax.axhline(1.0, color="k", lw=0.5)
            _mark_checkpoints(ax, comparison, t0, lo=x[0] + t0)
            ax.set_title(g if col == 0 else f"{g}, powered descent", fontsize=10)
            ax.grid(alpha=0.3)
            ax.set_xlabel(xlabel)
        axes[k, 0].set_ylabel("sigma ratio MC / LinCov")
        axes[k, 0].legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.83, -0.2),
                          ncol=5, frameon=False)
    return fig


def _nees_plot(comparison):
    d = comparison.nees
    fig, axes, panels = _two_panel_figure(comparison, 1, 3.6)
    t = d["time"].to_numpy()
    for ax, (sel, t0, xlabel) in zip(axes[0], panels):
        ax.plot(t[sel] - t0, d["nees"].to_numpy()[sel], lw=1.0, color="tab:purple",
                label="mean NEES")
        ax.fill_between(t[sel] - t0, d["lo"].to_numpy()[sel], d["hi"].to_numpy()[sel],
                        color="tab:green", alpha=0.2,
                        label=f"{100 * (1 - comparison.settings['alpha']):g} % band")
        _mark_checkpoints(ax, comparison, t0, lo=t[sel][0])
        ax.set_xlabel(xlabel)
        ax.grid(alpha=0.3)
    axes[0, 0].set_ylabel("NEES")
    axes[0, 0].set_title(f"NEES (outside the band at {comparison.nees_outside} of {len(d)} "
                         "times)", fontsize=10)
    axes[0, 1].set_title("powered descent", fontsize=10)
    axes[0, 0].legend(fontsize=7)
    return fig


def ellipse_axes(cov, k=3.0):
    """Full width, full height and angle (degrees, of the width axis from x) of the
    ``k``-sigma ellipse of a 2 x 2 covariance: ``2 k sqrt`` of its eigenvalues (largest
    first) along its eigenvectors."""
    cov = np.asarray(cov, dtype=float)
    if cov.shape != (2, 2) or not np.all(np.isfinite(cov)):
        raise ValueError(f"ellipse needs a finite 2 x 2 covariance, got {cov!r}")
    w, v = np.linalg.eigh(0.5 * (cov + cov.T))
    w = np.maximum(w, 0.0)
    major = v[:, 1]
    angle = float(np.degrees(np.arctan2(major[1], major[0])))
    return 2.0 * k * float(np.sqrt(w[1])), 2.0 * k * float(np.sqrt(w[0])), angle


def draw_ellipse(ax, cov, center=(0.0, 0.0), k=3.0, **style):
    """Add the ``k``-sigma ellipse of ``cov`` (2 x 2) at ``center`` to ``ax``; returns the
    :class:`matplotlib.patches.Ellipse`."""
    width, height, angle = ellipse_axes(cov, k)
    patch = Ellipse(center, width, height, angle=angle, fill=False, **style)
    ax.add_patch(patch)
    return patch


def _sample_cov(x, about_zero):
    """Sample second moment about zero (N) or covariance about the mean (N - 1)."""
    if about_zero:
        return x.T @ x / x.shape[0], np.zeros(x.shape[1])
    return np.cov(x, rowvar=False), x.mean(axis=0)


def scatter_figure(samples, lincov_cov, title, about_zero=True, axes=None):
    """Scatter of Monte Carlo position samples (N, 3: downrange, crosstrack, altitude, m)
    in the downrange-crosstrack and downrange-altitude planes, with the LinCov 3-sigma
    ellipse of ``lincov_cov`` (3 x 3) and the Monte Carlo sample 3-sigma ellipse.

    ``axes``: two axes to draw into (default a new figure). Returns the Figure.
    """
    x = np.asarray(samples, dtype=float)
    P = np.asarray(lincov_cov, dtype=float)
    created = axes is None
    if created:
        axes = Figure(figsize=(10, 4.4)).subplots(1, 2)
    fig = axes[0].figure
    s, center = _sample_cov(x, about_zero)
    for ax, j, label in zip(axes, (1, 2), ("crosstrack", "altitude")):
        sel = [0, j]
        ax.plot(x[:, 0], x[:, j], ".", ms=2.5, color="0.35", alpha=0.6,
                label=f"Monte Carlo ({x.shape[0]} runs)")
        draw_ellipse(ax, P[np.ix_(sel, sel)], (0.0, 0.0), color="tab:red", lw=1.6,
                     label="LinCov 3-sigma")
        draw_ellipse(ax, s[np.ix_(sel, sel)], center[sel], color="tab:blue", lw=1.2, ls="--",
                     label="Monte Carlo 3-sigma")
        ax.set_xlabel("downrange (m)")
        ax.set_ylabel(f"{label} (m)")
        ax.autoscale_view()
        ax.grid(alpha=0.3)
        ax.set_title(f"{title}: downrange-{label}", fontsize=9)
    axes[0].legend(fontsize=7, loc="upper right")
    if created:
        fig.subplots_adjust(left=0.08, right=0.98, bottom=0.12, top=0.92, wspace=0.25)
    return fig


def distribution_figure(comparison, checkpoint, runs):
    """Histogram with the LinCov Gaussian and a normal QQ plot (in LinCov sigmas) of each
    headline output with samples in ``runs`` ({output: (N,)}, the values at the
    checkpoint)."""
    names = [n for n in comparison.headline_outputs if n in runs]
    c = comparison.checkpoints[checkpoint]
    ncol = 3
    nrow = 2 * int(np.ceil(len(names) / ncol))
    fig = Figure(figsize=(12, 2.6 * nrow))
    axes = fig.subplots(nrow, ncol, squeeze=False)
    for k, name in enumerate(names):
        r, col = 2 * (k // ncol), k % ncol
        x = np.asarray(runs[name], dtype=float)
        sig = float(comparison.series(name)["sigma_lc"].to_numpy()[c.index])
        unit = _unit(name)
        ax = axes[r, col]
        ax.hist(x, bins=max(10, min(60, x.size // 10)), density=True, color="0.7",
                label="Monte Carlo")
        g = np.linspace(-4.0 * sig, 4.0 * sig, 200)
        ax.plot(g, stats.norm.pdf(g, scale=sig), color="tab:red", lw=1.4,
                label="LinCov N(0, sigma^2)")
        ax.set_title(f"{name} at {checkpoint}", fontsize=9)
        ax.set_xlabel(f"error ({unit})")
        ax.set_ylabel(f"density (1/{unit})")
        ax.locator_params(axis="x", nbins=5)
        if k == 0:
            ax.legend(fontsize=6)
        ax = axes[r + 1, col]
        q = stats.norm.ppf((np.arange(1, x.size + 1) - 0.5) / x.size)
        ax.plot(q, np.sort(x) / sig, ".", ms=2.5, color="0.3")
        ax.plot(q, q, color="tab:red", lw=1.2, label="LinCov")
        ax.set_xlabel("normal quantile")
        ax.set_ylabel("sample / LinCov sigma")
        ax.set_title(f"QQ: {name} (line: LinCov)", fontsize=9)
        ax.grid(alpha=0.3)
    for k in range(len(names), nrow // 2 * ncol):
        axes[2 * (k // ncol), k % ncol].set_visible(False)
        axes[2 * (k // ncol) + 1, k % ncol].set_visible(False)
    # fixed margins (tight_layout would draw the figure once more)
    fig.subplots_adjust(left=0.07, right=0.98, bottom=0.05, top=0.97, wspace=0.3, hspace=0.55)
    return fig


# ----------------------------------------------------------------------------- tables
_CP_COLUMNS = ("output", "ratio", "ratio_lo", "ratio_hi", "equiv_lo", "equiv_hi", "status",
               "sigma_mc", "sigma_lc", "mean_over_sigma", "gamma2")


def _checkpoint_rows(comparison, name):
    c = comparison.checkpoints[name]
    rows = comparison.table[comparison.table["headline"] & (comparison.table["time"] == c.time)]
    out = []
    for r in rows.itertuples():
        out.append([r.output, f"{r.ratio:.3f}", f"{r.ratio_lo:.3f}", f"{r.ratio_hi:.3f}",
                    f"{r.equiv_lo:.3f}", f"{r.equiv_hi:.3f}", c.status[r.output],
                    f"{r.sigma_mc:.4g}", f"{r.sigma_lc:.4g}", f"{r.mean_over_sigma:+.3f}",
                    f"{r.gamma2:.2f}"])
    return out


def _md_table(header, rows):
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(x).replace("|", "\\|") for x in r) + " |" for r in rows]
    return "\n".join(lines)


def _html_table(header, rows):
    h = "".join(f"<th>{html.escape(str(x))}</th>" for x in header)
    b = "".join("<tr>" + "".join(f"<td>{html.escape(str(x))}</td>" for x in r) + "</tr>"
                for r in rows)
    return f"<table><thead><tr>{h}</tr></thead><tbody>{b}</tbody></table>"


def _worst_sections(worst):
    """The "Worst runs" section of a :func:`validation.compare.worst_runs` frame (with a
    ``command`` column that rebuilds each run)."""
    labels = {"nees": "NEES (mean over the output times)",
              "landing_error_m": "landing navigation position error (m)"}
    out = [("h2", "Worst runs"),
           ("p", "The runs with the largest NEES against the LinCov position-velocity "
                 "covariance and the largest landing navigation position error; each command "
                 "rebuilds the run alone, bit-identical, from the campaign's scenario and seed.")]
    for crit, rows in worst.groupby("criterion", sort=False):
        out.append(("h3", labels.get(crit, crit)))
        out.append(("table", (("rank", "run", "value"),
                              [[int(r.rank), int(r.run), f"{r.value:.4g}"]
                               for r in rows.itertuples()])))
        out.append(("code", [f"{r.command}" for r in rows.itertuples()]))
    return out


def _sections(comparison, prov, worst=None, tails=None, requirement=None, residuals=None,
              touchdown=None):
    """Report content as a list of (kind, payload) shared by the Markdown and HTML."""
    s, rule = comparison.settings, comparison.rule
    decide = []
    if comparison.verdict == "inconclusive":
        decide = [("p", f"To decide it: {comparison.decide_text()}.")]
    out = [("h1", "Monte Carlo versus LinCov validation report"),
           ("verdict", f"Verdict: {comparison.verdict.upper()}"),
           ("list", list(comparison.reasons)),
           *decide,
           ("h2", "What this campaign can show"),
           ("list", [comparison.power_line(),
                     f"one decision per campaign at family-wise level {s['alpha']:g}: "
                     "'disagree' when the engines truly agree within "
                     f"+-{100 * s['tol']:.0f} % has probability at most {s['alpha']:g}, and "
                     "'agree' when one checkpoint item is truly outside it has probability "
                     f"at most {s['alpha']:g}, whatever the correlation between outputs and "
                     "times (docs/validation.md has the measured rates)"]),
           ("h2", "Provenance"),
           ("table", (("item", "value"), list(_prov_items(prov)))),
           ("h2", "Settings"),
           ("list", [f"runs N = {comparison.runs}; minimum N to show agreement within "
                     f"+-{100 * s['tol']:.0f} %: {comparison.min_runs}",
                     f"alpha = {s['alpha']:g}: equivalence by two one-sided tests at "
                     f"{s['alpha']:g} per checkpoint item; shown outside +-"
                     f"{100 * s['tol']:.0f} % by Holm over the {rule['checkpoint_items']} "
                     f"checkpoint items at {rule['checkpoint_alpha']:.3g} (first step "
                     f"{rule['checkpoint_level']:.3g}) and Bonferroni over the "
                     f"{rule['history_items']} items between them at "
                     f"{rule['history_level']:.3g} each",
                     "spread " + ("about zero (N dof)" if s["about_zero"]
                                  else "about the sample mean (N - 1 dof)"),
                     f"{comparison.failures} headline item(s) shown outside "
                     f"+-{100 * s['tol']:.0f} %; {comparison.equality_failures} of "
                     f"{comparison.comparisons} equality tests failed at {s['alpha']:g} each "
                     "(informative)",
                     f"kurtosis threshold {s['kurtosis_threshold']:g}; bootstrap resamples "
                     f"{s['bootstrap']}",
                     "headline outputs: " + ", ".join(comparison.headline_outputs)
                     + "; every other output is informative"]),
           ]
    out += _tail_sections(tails, requirement)
    out.append(("h2", "Checkpoints"))
    for name in CHECKPOINTS:
        c = comparison.checkpoints[name]
        ratios = ", ".join(f"{k} = {v:.3f}" for k, v in c.group_ratios.items())
        out.append(("h3", f"{name} (t = {c.time:g} s; requested {c.time_requested:g} s)"))
        out.append(("p", f"{'passed' if c.passed else 'not passed'}; RSS ratios: {ratios}"))
        out.append(("table", (_CP_COLUMNS, _checkpoint_rows(comparison, name))))
    out.append(("h2", "Failing headline items"))
    groups = comparison.failing_groups()
    if not groups:
        out.append(("p", "none"))
    for title, items in groups:
        out.append(("h3", title))
        out.append(("list", items))
    if comparison.notes:
        out.append(("h2", "Notes (informative)"))
        out.append(("list", list(comparison.notes)))
    if touchdown is not None:
        out += touchdown_sections(*touchdown)
    if residuals is not None and len(residuals.table):
        out += residual_sections(residuals)
    if worst is not None and len(worst):
        out += _worst_sections(worst)
    out.append(("h2", "Plots"))
    return out


def _tail_sections(tails, requirement):
    """The "Tails" section (:func:`validation.tails.tail_table`) and the requirement."""
    out = []
    if tails is not None and len(tails):
        out += [("h2", "Tails"),
                ("p", "Monte Carlo quantiles of the navigation position error norms (and the "
                      "site-relative error at landing) with their 95 % distribution-free "
                      "intervals (order statistics), beside the quantile LinCov's Gaussian "
                      "predicts. 'MC heavier': the Monte Carlo quantile is shown above "
                      "LinCov's. Informative; each interval holds on its own."),
                ("list", tail_lines(tails)),
                ("table", (("checkpoint", "quantity", "p", "MC (m)", "95 % interval (m)",
                            "LinCov (m)", "statement"),
                           [[r.checkpoint, r.quantity, f"{100 * r.p:g} %", f"{r.mc:.4g}",
                             f"[{r.mc_lo:.4g}, "
                             + ("inf" if not np.isfinite(r.mc_hi) else f"{r.mc_hi:.4g}") + "]",
                             f"{r.lincov:.4g}", r.statement] for r in tails.itertuples()]))]
    if requirement is not None:
        out += [("h2", "Requirement"), ("p", requirement["statement"])]
    return out


def _render_md(sections, images):
    lines = []
    for kind, x in sections:
        if kind == "h1":
            lines += [f"# {x}", ""]
        elif kind == "h2":
            lines += [f"## {x}", ""]
        elif kind == "h3":
            lines += [f"### {x}", ""]
        elif kind == "verdict":
            lines += [f"**{x}**", ""]
        elif kind == "p":
            lines += [x, ""]
        elif kind == "list":
            lines += [f"- {i}" for i in x] + [""]
        elif kind == "table":
            lines += [_md_table(*x), ""]
        elif kind == "code":
            lines += ["```bash"] + list(x) + ["```", ""]
        elif kind == "figure":
            fname, caption, _ = _named(images, x)
            lines += [f"![{caption}]({fname})", ""]
    for fname, caption, _ in _rest(sections, images):
        lines += [f"![{caption}]({fname})", ""]
    lines += ["The full table is in `comparisons.csv` (one row per output and time).", ""]
    return "\n".join(lines)


_CSS = """body{font-family:sans-serif;max-width:1000px;margin:2em auto;color:#222}
table{border-collapse:collapse;font-size:0.85em;margin:0.5em 0}
td,th{border:1px solid #bbb;padding:2px 6px;text-align:left}
.verdict{font-size:1.3em;font-weight:bold;padding:0.3em 0.6em;display:inline-block}
.agree{background:#d8f0d8}.disagree{background:#f4d0d0}.inconclusive{background:#f4ecc8}
img{max-width:100%}
pre{background:#f4f4f4;padding:0.4em;overflow-x:auto;font-size:0.8em}"""


def _named(images, stem):
    """The image (file name, caption, bytes) of the figure ``stem``."""
    for image in images:
        if image[0].rsplit(".", 1)[0] == stem:
            return image
    raise ValueError(f"the report item ('figure', {stem!r}) names no figure")


def _rest(sections, images):
    """The images no ``("figure", stem)`` item shows: the plots at the end."""
    shown = {x for kind, x in sections if kind == "figure"}
    return [im for im in images if im[0].rsplit(".", 1)[0] not in shown]


def _html_figure(fname, caption, data):
    """A figure embedded as a data URI (a PDF in an ``<object>``, the others in an
    ``<img>``), captioned with its file name."""
    mime = FIGURE_FORMATS[fname.rsplit(".", 1)[1]]
    uri = f"data:{mime};base64,{base64.b64encode(data).decode('ascii')}"
    cap, name = html.escape(caption), html.escape(fname)
    if mime == "application/pdf":
        body = (f'<object data="{uri}" type="{mime}" width="100%" height="600">'
                f"<p>{name}</p></object>")
    else:
        body = f'<img alt="{cap}" src="{uri}">'
    return f"<figure>{body}<figcaption>{cap} ({name})</figcaption></figure>"


def _render_html(sections, images, verdict):
    parts = ["<!DOCTYPE html>", '<html lang="en"><head><meta charset="utf-8">',
             "<title>Monte Carlo versus LinCov validation report</title>",
             f"<style>{_CSS}</style></head><body>"]
    for kind, x in sections:
        if kind in ("h1", "h2", "h3"):
            parts.append(f"<{kind}>{html.escape(x)}</{kind}>")
        elif kind == "verdict":
            parts.append(f'<p class="verdict {html.escape(verdict)}">{html.escape(x)}</p>')
        elif kind == "p":
            parts.append(f"<p>{html.escape(x)}</p>")
        elif kind == "list":
            parts.append("<ul>" + "".join(f"<li>{html.escape(i)}</li>" for i in x) + "</ul>")
        elif kind == "table":
            parts.append(_html_table(*x))
        elif kind == "code":
            parts.append("<pre>" + "\n".join(html.escape(i) for i in x) + "</pre>")
        elif kind == "figure":
            parts.append(_html_figure(*_named(images, x)))
    parts.extend(_html_figure(*image) for image in _rest(sections, images))
    parts.append("<p>The full table is in comparisons.csv (one row per output and time).</p>")
    parts.append("</body></html>")
    return "\n".join(parts)


# ------------------------------------------------------------------------------ entry
def write_report(comparison, out_dir, provenance, mc_runs_for_plots=None, position_cov=None,
                 worst=None, checkpoint_samples=None, tails=None, requirement=None,
                 residuals=None, touchdown=None, extra_sections=None, figures=None,
                 figure_format="png", extra_summary=None):
    """Write the Markdown, HTML, CSV, JSON and PNG report of a comparison.

    Parameters
    ----------
    comparison : Comparison
        From :func:`validation.compare.build_comparison`.
    out_dir : str or Path
        Directory to write into (created if missing).
    provenance : dict
        Root seed, scenario content hash, code version and anything else worth recording;
        ``runs`` (checked against the comparison), ``date`` (UTC now) and package
        ``versions`` are filled in when absent. Missing standard keys read "(not given)".
    mc_runs_for_plots : dict of str -> array_like, shape (n, T), optional
        Per-run errors of compared outputs to draw (at most ``MAX_PLOTTED_RUNS`` runs,
        evenly spaced over the run index, in the error plots; all of them in the
        histograms, QQ plots and scatter plots unless ``checkpoint_samples`` is given).
    checkpoint_samples : dict of str -> dict of str -> array_like, shape (N,), optional
        ``{output: {checkpoint: samples}}``: every run's value at each checkpoint, for the
        histograms, QQ plots and scatter plots (so that the traces need only a sample of
        the runs). Default: ``mc_runs_for_plots`` at the checkpoints.
    position_cov : dict, optional
        ``{"nav_pos": (T, 3, 3), "disp_pos": (T, 3, 3)}``: LinCov covariances of the
        navigation error and the dispersion in position, LVLH (downrange, crosstrack,
        altitude), m^2. A group's scatter plots need these and the samples of its three
        outputs (:data:`SCATTER_GROUPS`) in ``mc_runs_for_plots``.
    worst : pandas.DataFrame, optional
        :func:`validation.compare.worst_runs` with a ``command`` column: the "Worst runs"
        section.
    tails, requirement : optional
        :func:`validation.tails.tail_table` and :func:`validation.tails.requirement`: the
        "Tails" and "Requirement" sections (and their keys in ``summary.json``).
    residuals : validation.residuals.ResidualCheck, optional
        The "Filter residuals" section, ``residuals.png`` and ``residuals.csv`` (one row
        per update).
    touchdown : (dict, pandas.DataFrame), optional
        The "Touchdown" section (:mod:`validation.touchdown`).
    extra_sections : list of (kind, payload), optional
        Report items placed after the others, before the plots (e.g.
        :func:`validation.drivers.drivers_sections`); a ``("figure", stem)`` item shows
        the figure ``stem`` of ``figures`` there.
    figures : list of (stem, caption, matplotlib Figure), optional
        More figures, written like the others (``<stem>.<figure_format>``).
    figure_format : str
        "png" (default), "svg" or "pdf": the figure files; the HTML embeds them (PDF in an
        ``<object>``), the Markdown links them.
    extra_summary : dict, optional
        More keys of ``summary.json`` (e.g. the campaign's ``saturated_runs``).

    Returns
    -------
    dict
        File role -> Path of every file written.
    """
    if not isinstance(comparison, Comparison):
        raise ValueError("write_report needs a validation.compare.Comparison")
    if figure_format not in FIGURE_FORMATS:
        raise ValueError(f"figure_format {figure_format!r}: expected one of "
                         f"{', '.join(FIGURE_FORMATS)}")
    prov = _provenance(comparison, provenance)
    T = comparison.times.size
    runs_for = {}
    for name, a in (mc_runs_for_plots or {}).items():
        if name not in comparison.outputs:
            raise ValueError(f"mc_runs_for_plots names an unknown output {name!r}")
        a = np.asarray(a, dtype=float)
        if a.ndim != 2 or a.shape[1] != T:
            raise ValueError(f"mc_runs_for_plots[{name!r}] must have shape (N, {T}), got {a.shape}")
        runs_for[name] = a
    at_cp = {n: {cp: a[:, comparison.checkpoints[cp].index] for cp in CHECKPOINTS}
             for n, a in runs_for.items()}
    for name, by_cp in (checkpoint_samples or {}).items():
        if name not in comparison.outputs:
            raise ValueError(f"checkpoint_samples names an unknown output {name!r}")
        missing = [cp for cp in CHECKPOINTS if cp not in by_cp]
        if missing:
            raise ValueError(f"checkpoint_samples[{name!r}] lacks checkpoints {missing}")
        at_cp[name] = {cp: np.asarray(by_cp[cp], dtype=float) for cp in CHECKPOINTS}
    covs = {}
    for name, c in (position_cov or {}).items():
        if name not in SCATTER_GROUPS:
            raise ValueError(f"position_cov names an unknown group {name!r}; known: "
                             f"{', '.join(SCATTER_GROUPS)}")
        c = np.asarray(c, dtype=float)
        if c.shape != (T, 3, 3):
            raise ValueError(f"position_cov[{name!r}] must have shape ({T}, 3, 3), got {c.shape}")
        covs[name] = c
    if worst is not None and "command" not in worst:
        raise ValueError("worst needs a 'command' column (the command that rebuilds each run)")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)

    def draw(fig):  # the file's bytes at once: no figure held longer
        return figure_bytes(fig, figure_format, dpi=100)

    images = []  # the scatter and the distributions first: what analysts look at first
    for cp in SCATTER_CHECKPOINTS:
        j = comparison.checkpoints[cp].index
        for group, (title, names) in SCATTER_GROUPS.items():
            if group in covs and all(n in at_cp for n in names):
                x = np.stack([at_cp[n][cp] for n in names], axis=1)
                fig = scatter_figure(x, covs[group][j], f"{title} at {cp}",
                                     comparison.settings["about_zero"])
                images.append((f"scatter_{group}_{cp}", f"{title} at {cp}: Monte Carlo "
                               "scatter, LinCov and sample 3-sigma ellipses", draw(fig)))
    if any(n in at_cp for n in comparison.headline_outputs):
        for cp in CHECKPOINTS:
            images.append((f"distribution_{cp}", f"distribution at {cp}: histogram with the "
                           "LinCov Gaussian, normal QQ plot in LinCov sigmas",
                           draw(distribution_figure(comparison, cp, {
                               n: v[cp] for n, v in at_cp.items()}))))
    for name in comparison.headline_outputs:
        images.append((f"errors_{_safe_name(name)}", f"{name}: errors against time",
                       draw(_error_plot(comparison, name, runs_for.get(name)))))
    images.append(("sigma_ratio", "sigma ratio against time with the equivalence band",
                   draw(_ratio_plot(comparison))))
    if comparison.nees is not None:
        images.append(("nees", "NEES against time with its band",
                       draw(_nees_plot(comparison))))
    if residuals is not None and len(residuals.table):
        images.append(("residuals", "filter residuals against time: innovation sigma "
                       "ratio MC / LinCov per row, run-averaged NIS / m with LinCov's "
                       "prediction", draw(residual_figure(residuals))))
    images += [(stem, caption, draw(fig)) for stem, caption, fig in figures or ()]
    images = [(f"{stem}.{figure_format}", caption, data) for stem, caption, data in images]

    written = {}
    for fname, _, data in images:
        _atomic_write(out / fname, data)
        written[fname] = out / fname
        for fmt in FIGURE_FORMATS:  # the same figure left by a report in another format
            if fmt != figure_format:
                (out / fname).with_suffix("." + fmt).unlink(missing_ok=True)
    _atomic_write(out / "comparisons.csv", comparison.table.to_csv(index=False).encode())
    written["comparisons.csv"] = out / "comparisons.csv"
    if residuals is not None:
        _atomic_write(out / "residuals.csv", residuals.per_update.to_csv(index=False).encode())
        written["residuals.csv"] = out / "residuals.csv"
    summary = summary_json(comparison, tails=tails, requirement=requirement,
                           residuals=residuals, touchdown=touchdown)
    summary["provenance"] = _jsonable(prov)
    summary.update(_jsonable(extra_summary or {}))
    if worst is not None:
        summary["worst_runs"] = _jsonable(worst.to_dict(orient="records"))
    _atomic_write(out / "summary.json", (json.dumps(summary, indent=2) + "\n").encode())
    written["summary.json"] = out / "summary.json"
    sections = _sections(comparison, prov, worst, tails, requirement, residuals, touchdown)
    sections[-1:-1] = list(extra_sections or ())  # before the plots
    _atomic_write(out / "report.md", _render_md(sections, images).encode())
    written["report.md"] = out / "report.md"
    _atomic_write(out / "report.html",
                  _render_html(sections, images, comparison.verdict).encode())
    written["report.html"] = out / "report.html"
    return written
