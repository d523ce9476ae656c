"""Reports of the TRN requirement study: grids (Markdown, CSV, a Figure of tables), the
budget plot of a cell (Figs. A1-A10 design) and the files of a study."""

import os

import numpy as np
import pandas as pd

from lincov.parallel import map_ordered
from lincov.trn_cells import BUDGET_GROUPS, SCHEDULE_LABELS, SIGMA_UNITS, TRN_TYPES
from lunarnav.io import (atomic_write_bytes, atomic_write_json, atomic_write_text, figure_bytes,
                         markdown_table, write_csv)


def grid_markdown(study, trajectory, type_):
    text = study.grid(trajectory, type_, text=True)
    text = text.assign(schedule=[SCHEDULE_LABELS[s] for s in text["schedule"]])
    unit = "sigma_pos (m)" if type_ == "position" else "sigma_ang (rad, arcsec in brackets)"
    head = (f"## {type_.capitalize()} TRN, {trajectory} trajectory\n\nRequired instrument "
            f"accuracy {unit} for a landing relative navigation error of "
            f"{study.requirement_m:g} m 3-sigma. Rows: schedule; columns: region. "
            "\"cannot meet (X m)\": even a perfect instrument leaves X m 3-sigma.")
    if type_ == "angles":
        head += (" These are linear (LinCov) results: where the line of sight to the "
                 "landmark is uncertain the nonlinear closed loop can miss them (Monte Carlo "
                 "checks in docs/trn_study.md); confirm a cell with "
                 "`lunarnav study trn-check`.")
    return head + "\n\n" + markdown_table(pd.DataFrame(text))


def plot_grids(study):
    """The four grids as one Figure of tables; infeasible cells shaded."""
    from matplotlib.figure import Figure  # here: matplotlib loads only when a figure is drawn

    trajs = []
    for r in study.results:
        if r.cell.trajectory not in trajs:
            trajs.append(r.cell.trajectory)
    types = [t for t in TRN_TYPES if any(r.cell.type == t for r in study.results)]
    fig = Figure(figsize=(7.5 * len(trajs), 2.4 * len(types)))
    axes = fig.subplots(len(types), len(trajs), squeeze=False)
    for i, typ in enumerate(types):
        for j, tr in enumerate(trajs):
            ax = axes[i][j]
            ax.axis("off")
            text = study.grid(tr, typ, text=True)
            cols = [c for c in text.columns if c != "schedule"]
            cells, colours = [], []
            for _, row in text.iterrows():
                cells.append([row[c].replace(" (", "\n(") for c in cols])
                colours.append(["0.78" if row[c].startswith("cannot") else "white" for c in cols])
            tab = ax.table(cellText=cells, cellColours=colours, colLabels=cols,
                           rowLabels=[SCHEDULE_LABELS[s] for s in text["schedule"]],
                           loc="center", cellLoc="center")
            tab.auto_set_font_size(False)
            tab.set_fontsize(7.5)
            tab.scale(1.0, 2.0)
            unit = "sigma_pos" if typ == "position" else "sigma_ang"
            ax.set_title(f"{typ} TRN, {tr} trajectory: required {unit} "
                         f"({study.requirement_m:g} m 3-sigma at landing)", fontsize=9)
    fig.tight_layout()
    return fig


def plot_budget(frame, result, window=None, ax=None):
    """Relative navigation error budget against altitude (Figs. A1-A10 design); returns
    the Figure (``ax``: draw into these axes)."""
    from matplotlib.figure import Figure  # here: as above

    own = ax is None
    if own:
        ax = Figure(figsize=(8, 5)).add_subplot()
    fig = ax.figure
    x = np.maximum(frame["altitude_m"].to_numpy(), 10.0) / 1e3     # clip at 10 m (log axis)
    ax.loglog(x, frame["total"], color="k", lw=2, label="total")
    labels = {"map": "map error", "map_tie": "map-tie", "inertial_instruments":
              "baseline inertial instruments", "trn_instrument": "TRN instrument",
              "other": "other (initial state, gravity, disturbances, actuators)"}
    for g in BUDGET_GROUPS:
        y = frame[g].to_numpy()
        if np.any(y > 0):
            ax.loglog(x, np.where(y > 0, y, np.nan), label=labels.get(g, g))
    if window is not None:
        ax.axvspan(max(min(window), 10.0) / 1e3, max(window) / 1e3, color="0.9", zorder=0,
                   label="TRN operating region")
    top = float(np.nanmax(frame["total"].to_numpy()))
    ax.set_ylim(1.0, 2.0 * top)
    ax.axhline(result.requirement_m, color="r", ls=":", lw=1)
    ax.invert_xaxis()
    ax.set_xlabel("altitude (km)")
    ax.set_ylabel("3-sigma relative position error (m)")
    c = result.cell
    ax.set_title(f"{c.trajectory} trajectory, {c.type} TRN, region {c.region}, every 10 s: "
                 f"sigma = {result.required_sigma:.3g} {result.unit}", fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    if own:   # fixed margins: one axes needs no layout engine (tight_layout took ~0.5 s)
        fig.subplots_adjust(left=0.1, right=0.97, bottom=0.11, top=0.93)
    return fig


def _figure(job):
    """File bytes of ``plot(*args)`` for ``job = (fmt, plot, args)``."""

    fmt, plot, args = job
    return figure_bytes(plot(*args), fmt)


def write_outputs(study, out_dir, plots=True, workers=None, figure_format="png"):
    """Write the grids (CSV, Markdown, figures), the cells (CSV, JSON) and the budgets; the
    figures (``figure_format``: png, svg or pdf) are drawn on ``workers`` processes
    (:func:`lincov.parallel.map_ordered`).

    Returns the list of written paths.
    """

    os.makedirs(out_dir, exist_ok=True)
    paths = []
    trajs = []
    for r in study.results:
        if r.cell.trajectory not in trajs:
            trajs.append(r.cell.trajectory)
    types = [t for t in TRN_TYPES if any(r.cell.type == t for r in study.results)]
    md = [f"# TRN instrument requirements\n\nLanding relative navigation error requirement "
          f"{study.requirement_m:g} m 3-sigma; sigma in SI ({SIGMA_UNITS['position']} for "
          f"position, {SIGMA_UNITS['angles']} for angles).\n"]
    for typ in types:
        for tr in trajs:
            stem = f"trn_{typ}_{tr}"
            paths.append(write_csv(study.grid(tr, typ, text=True),
                                   os.path.join(out_dir, stem + ".csv")))
            md.append(grid_markdown(study, tr, typ))
    paths.append(atomic_write_text(os.path.join(out_dir, "trn_requirements.md"), "\n".join(md)))
    rows = []
    for r in study.results:
        rec = r.to_json()
        rec.update(unit=r.unit, landing_error_m=r.landing_error_m, sigma_perfect=r.sigma_perfect,
                   evaluations=len(r.evaluations), requirement_m=r.requirement_m)
        rows.append(rec)
    paths.append(write_csv(pd.DataFrame(rows), os.path.join(out_dir, "trn_cells.csv")))
    paths.append(atomic_write_json(os.path.join(out_dir, "trn_cells.json"), study.to_json()))
    ext = "." + figure_format
    figures = [(os.path.join(out_dir, "trn_requirements" + ext), (plot_grids, (study,)))]
    for (tr, typ, reg), frame in study.budgets.items():
        stem = f"budget_{tr}_{typ}_{reg}_10s"
        paths.append(write_csv(frame, os.path.join(out_dir, stem + ".csv")))
        res = study.cell(tr, typ, reg, "10s")
        alt = frame["altitude_m"].to_numpy()
        inside = frame["trn_window"].to_numpy(dtype=bool)
        window = (alt[inside].min(), alt[inside].max()) if inside.any() else None
        figures.append((os.path.join(out_dir, stem + ext), (plot_budget, (frame, res, window))))
    if plots:
        drawn = map_ordered(_figure, [(figure_format, *job) for _, job in figures],
                            workers=workers)
        paths.extend(atomic_write_bytes(path, data) for (path, _), data in zip(figures, drawn))
    return [str(p) for p in paths]
