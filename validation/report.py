"""Reports of a Monte Carlo versus LinCov comparison.

:func:`write_report` writes into one directory:

* ``report.md`` and ``report.html`` -- verdict, reasons, provenance, checkpoint tables,
  failing items and plots; the HTML is self-contained (inline CSS, PNGs embedded as
  base64 data URIs, no scripts, no external references);
* ``comparisons.csv`` -- the full table, one row per (output, time);
* ``summary.json`` -- :func:`summary_json` plus the provenance;
* ``errors_<output>.png`` for each headline output (per-run errors, LinCov +-3 sigma,
  Monte Carlo sample +-3 sigma), ``sigma_ratio.png`` (ratio against time with the
  equivalence band) and ``nees.png`` (when the comparison has a NEES series).

Every file is written atomically: to a temporary file in the same directory, then moved
into place with ``os.replace``. Figures use matplotlib's Agg canvas directly (no pyplot
state).
"""

import base64
import contextlib
import datetime as _dt
import html
import io
import json
import platform
import re
from importlib import metadata
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from validation.compare import CHECKPOINTS, Comparison

from lunarnav.io import atomic_write_bytes

__all__ = ["write_report", "summary_json"]

#: at most this many runs are drawn in the per-run error plots
MAX_PLOTTED_RUNS = 50

#: provenance keys shown first, in this order
PROVENANCE_KEYS = ("root_seed", "scenario", "scenario_hash", "code_hash", "runs", "date",
                   "versions")

_PACKAGES = ("lunarnav", "numpy", "scipy", "numba", "pandas", "matplotlib")
_UNITS = {"nav_pos": "m", "nav_vel": "m/s"}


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
def summary_json(comparison):
    """Machine-readable summary of a comparison.

    Returns
    -------
    dict
        ``{"verdict", "runs", "failures", "allowed_failures", "comparisons", "min_runs",
        "tolerance", "reasons", "checkpoints": {name: {"time", "nav_position_ratio",
        "nav_velocity_ratio", "passed", "items": {output: {"ratio", "interval",
        "status"}}}}, "nees": {...} or None}``; plain Python types only (NaN -> None).
    """
    if not isinstance(comparison, Comparison):
        raise ValueError("summary_json needs a validation.compare.Comparison")
    cps = {}
    for name, c in comparison.checkpoints.items():
        d = {"time": c.time, "time_requested": c.time_requested}
        d.update(c.group_ratios)
        d["passed"] = c.passed
        d["items"] = {o: {"ratio": c.ratios[o], "interval": list(c.intervals[o]),
                          "status": c.status[o]} for o in c.ratios}
        cps[name] = d
    nees = None
    if comparison.nees is not None:
        nees = {"times": len(comparison.nees), "outside": comparison.nees_outside,
                "allowed": comparison.nees_allowed}
    return _jsonable({
        "verdict": comparison.verdict,
        "runs": comparison.runs,
        "failures": comparison.failures,
        "allowed_failures": comparison.allowed_failures,
        "comparisons": comparison.comparisons,
        "min_runs": comparison.min_runs,
        "tolerance": comparison.settings["tol"],
        "alpha": comparison.settings["alpha"],
        "multiplicity": comparison.settings["multiplicity"],
        "reasons": list(comparison.reasons),
        "failing": [e for e in comparison.failing["evidence"]],
        "checkpoints": cps,
        "nees": nees,
    })


# ----------------------------------------------------------------------------- plots
def _png(fig):
    FigureCanvasAgg(fig)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    return buf.getvalue()


def _mark_checkpoints(ax, comparison):
    for name in CHECKPOINTS:
        c = comparison.checkpoints[name]
        ax.axvline(c.time, color="0.5", lw=0.8, ls=":")
        ax.annotate(name, (c.time, 1.0), xycoords=("data", "axes fraction"), rotation=90,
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
    fig = Figure(figsize=(8, 4.2))
    ax = fig.add_subplot()
    n_drawn = 0
    if runs is not None:
        idx = np.unique(np.linspace(0, runs.shape[0] - 1, min(runs.shape[0], MAX_PLOTTED_RUNS))
                        .round().astype(int))
        ax.plot(t, runs[idx].T, color="0.55", lw=0.4, alpha=0.6)
        n_drawn = idx.size
    ax.plot(t, 3 * s_lc, color="tab:red", lw=1.6, label="LinCov +-3 sigma")
    ax.plot(t, -3 * s_lc, color="tab:red", lw=1.6)
    ax.plot(t, 3 * s_mc, color="tab:blue", lw=1.2, ls="--", label="Monte Carlo +-3 sigma")
    ax.plot(t, -3 * s_mc, color="tab:blue", lw=1.2, ls="--")
    ax.plot(t, rows["mean"].to_numpy(), color="tab:blue", lw=0.8, ls=":", label="Monte Carlo mean")
    _mark_checkpoints(ax, comparison)
    title = f"{output}" + (f" ({n_drawn} of {runs.shape[0]} runs drawn)" if runs is not None else "")
    ax.set_title(title, fontsize=10)
    ax.set_xlabel("time (s)")
    ax.set_ylabel(f"error ({_unit(output)})")
    ax.legend(fontsize=7, loc="lower left")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return _png(fig)


def _ratio_plot(comparison):
    groups = list(comparison.headline.items())
    fig = Figure(figsize=(8, 3.2 * len(groups)))
    tol = comparison.settings["tol"]
    for k, (g, names) in enumerate(groups):
        ax = fig.add_subplot(len(groups), 1, k + 1)
        band = None
        for n in names:
            rows = comparison.series(n)
            t = rows["time"].to_numpy()
            ax.plot(t, rows["ratio"].to_numpy(), lw=1.0, label=n)
            if band is None:
                band = (t, rows["equiv_lo"].to_numpy(), rows["equiv_hi"].to_numpy())
        t, lo, hi = band
        ax.fill_between(t, lo, hi, color="tab:green", alpha=0.15,
                        label=f"equivalence band ({names[0]})")
        ax.axhline(1 - tol, color="k", lw=0.8, ls="--")
        ax.axhline(1 + tol, color="k", lw=0.8, ls="--", label=f"1 +- {tol:g}")
        ax.axhline(1.0, color="k", lw=0.5)
        _mark_checkpoints(ax, comparison)
        ax.set_ylabel("sigma ratio MC / LinCov")
        ax.set_title(g, fontsize=10)
        ax.legend(fontsize=7, loc="lower center", ncol=3, framealpha=0.8)
        ax.grid(alpha=0.3)
    ax.set_xlabel("time (s)")
    fig.tight_layout()
    return _png(fig)


def _nees_plot(comparison):
    d = comparison.nees
    fig = Figure(figsize=(8, 3.6))
    ax = fig.add_subplot()
    ax.plot(d["time"], d["nees"], lw=1.0, color="tab:purple", label="mean NEES")
    ax.fill_between(d["time"], d["lo"], d["hi"], color="tab:green", alpha=0.2,
                    label=f"{100 * (1 - comparison.settings['alpha']):g} % band")
    _mark_checkpoints(ax, comparison)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("NEES")
    ax.set_title(f"NEES (outside the band at {comparison.nees_outside} of {len(d)} times)",
                 fontsize=10)
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return _png(fig)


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


def _sections(comparison, prov):
    """Report content as a list of (kind, payload) shared by the Markdown and HTML."""
    s = comparison.settings
    out = [("h1", "Monte Carlo versus LinCov validation report"),
           ("verdict", f"Verdict: {comparison.verdict.upper()}"),
           ("list", list(comparison.reasons)),
           ("h2", "Provenance"),
           ("table", (("item", "value"), list(_prov_items(prov)))),
           ("h2", "Settings"),
           ("list", [f"runs N = {comparison.runs}; minimum N to show agreement within "
                     f"+-{100 * s['tol']:.0f} %: {comparison.min_runs}",
                     f"alpha = {s['alpha']:g} (equality test two-sided; equivalence: two "
                     f"one-sided tests at {s['alpha']:g} each)",
                     "spread " + ("about zero (N dof)" if s["about_zero"]
                                  else "about the sample mean (N - 1 dof)"),
                     f"multiple comparisons: {s['multiplicity']}; {comparison.failures} of "
                     f"{comparison.comparisons} headline comparisons failed, allowed "
                     f"{comparison.allowed_failures}",
                     f"kurtosis threshold {s['kurtosis_threshold']:g}; bootstrap resamples "
                     f"{s['bootstrap']}",
                     "headline outputs: " + ", ".join(comparison.headline_outputs)
                     + "; every other output is informative"]),
           ("h2", "Checkpoints")]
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
    out.append(("h2", "Plots"))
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
    for fname, caption, _ in images:
        lines += [f"![{caption}]({fname})", ""]
    lines += ["The full table is in `comparisons.csv` (one row per output and time).", ""]
    return "\n".join(lines)


_CSS = """body{font-family:sans-serif;max-width:1000px;margin:2em auto;color:#222}
table{border-collapse:collapse;font-size:0.85em;margin:0.5em 0}
td,th{border:1px solid #bbb;padding:2px 6px;text-align:left}
.verdict{font-size:1.3em;font-weight:bold;padding:0.3em 0.6em;display:inline-block}
.agree{background:#d8f0d8}.disagree{background:#f4d0d0}.inconclusive{background:#f4ecc8}
img{max-width:100%}"""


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
    for _, caption, png in images:
        data = base64.b64encode(png).decode("ascii")
        parts.append(f'<figure><img alt="{html.escape(caption)}" '
                     f'src="data:image/png;base64,{data}"><figcaption>{html.escape(caption)}'
                     "</figcaption></figure>")
    parts.append("<p>The full table is in comparisons.csv (one row per output and time).</p>")
    parts.append("</body></html>")
    return "\n".join(parts)


# ------------------------------------------------------------------------------ entry
def write_report(comparison, out_dir, provenance, mc_runs_for_plots=None):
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
    mc_runs_for_plots : dict of str -> array_like, shape (N, T), optional
        Per-run errors of headline outputs to draw (at most ``MAX_PLOTTED_RUNS`` runs,
        evenly spaced over the run index, are drawn).

    Returns
    -------
    dict
        File role -> Path of every file written.
    """
    if not isinstance(comparison, Comparison):
        raise ValueError("write_report needs a validation.compare.Comparison")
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
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)

    images = []
    for name in comparison.headline_outputs:
        images.append((f"errors_{_safe_name(name)}.png", f"{name}: errors against time",
                       _error_plot(comparison, name, runs_for.get(name))))
    images.append(("sigma_ratio.png", "sigma ratio against time with the equivalence band",
                   _ratio_plot(comparison)))
    if comparison.nees is not None:
        images.append(("nees.png", "NEES against time with its band", _nees_plot(comparison)))

    written = {}
    for fname, _, png in images:
        _atomic_write(out / fname, png)
        written[fname] = out / fname
    _atomic_write(out / "comparisons.csv", comparison.table.to_csv(index=False).encode())
    written["comparisons.csv"] = out / "comparisons.csv"
    summary = summary_json(comparison)
    summary["provenance"] = _jsonable(prov)
    _atomic_write(out / "summary.json", (json.dumps(summary, indent=2) + "\n").encode())
    written["summary.json"] = out / "summary.json"
    sections = _sections(comparison, prov)
    _atomic_write(out / "report.md", _render_md(sections, images).encode())
    written["report.md"] = out / "report.md"
    _atomic_write(out / "report.html",
                  _render_html(sections, images, comparison.verdict).encode())
    written["report.html"] = out / "report.html"
    return written
