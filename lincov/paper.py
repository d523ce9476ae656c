"""Side-by-side comparison with the paper's Table 5, Table 6 and Figs. 9-12.

The published values live in ``lunarnav/data/paper_results.toml`` (one value per table or figure
cell, 3-sigma). :func:`compare` runs the three studies on one scenario --
:func:`lincov.studies.error_sources_study`, :func:`lincov.studies.sensor_config_study` and
:func:`lincov.trn_study.run_study` on that trajectory -- and pairs every cell with the paper's
(the TRN cells with Figs. 9-10 on the high trajectory, Figs. 11-12 on the low one)::

    from lunarnav.scenario import load_scenario
    from lincov import paper
    cmp = paper.compare(load_scenario("high-paper"))
    cmp.scores()             # cells within +-25 %, TRN feasibility matches, TRN within x1.5
    cmp.to_json()            # {"table5": [...], "table6": [...], "trn_high": [...], "trn_low": []}

Ratios are ours / paper. A TRN cell compares the required accuracy when both sides find it
feasible, the perfect-instrument landing error when both find it infeasible, and has no ratio
(``feasibility_match`` False) otherwise.
"""

import math
import os
import tomllib
from dataclasses import dataclass, field
from importlib import resources

import numpy as np
import pandas as pd

from lincov import studies, trn_study
from lunarnav.io import atomic_write_text, markdown_table, save_figure, write_csv

#: Tolerances of the scores: Tables 5-6 within +-25 %, TRN values within a factor 1.5.
TABLE_TOL = 0.25
TRN_FACTOR = 1.5
CHECKPOINTS = ("pdi", "braking_end", "landing")
#: The paper's TRN figures of each trajectory design: Figs. 9-10 (high), Figs. 11-12 (low).
TRN_FIGURES = {"high": "trn_high", "low": "trn_low"}


def paper_results():
    """The published values (``lunarnav/data/paper_results.toml``) as a dict."""
    with (resources.files("lunarnav") / "data" / "paper_results.toml").open("rb") as fh:
        return tomllib.load(fh)


def _ratio(ours, paper):
    return float(ours) / float(paper) if paper else math.nan


def _parse_trn(value):
    """(feasible, number): a required accuracy, or ``"cannot NNN"`` -> (False, NNN m)."""
    if isinstance(value, str):
        word, _, num = value.partition(" ")
        if word != "cannot":
            raise ValueError(f"paper_results.toml: TRN cell {value!r} is neither a number nor "
                             "'cannot NNN'")
        return False, float(num)
    return True, float(value)


def table5_rows(frame, paper=None):
    """Pair :func:`lincov.studies.error_sources_study` output (m) with Table 5."""
    paper = paper or paper_results()
    t5 = paper["table5"]
    rows = []
    for _, r in frame.iterrows():
        ref = t5[r["source"]]
        for k, cp in enumerate(CHECKPOINTS):
            ours = float(r[f"{cp}_m"])
            rows.append({"row": r["source"], "checkpoint": cp, "ours": ours,
                         "paper": float(ref[k]), "ratio": _ratio(ours, ref[k])})
    return rows


def table6_rows(frame, paper=None):
    """Pair :func:`lincov.studies.sensor_config_study` output (km) with Table 6."""
    paper = paper or paper_results()
    t6 = paper["table6"]
    configs = t6["configs"]
    rows = []
    for _, r in frame.iterrows():
        alt = int(round(float(r["max_altitude_km"])))
        ref = t6[r["initial"]][str(alt)][configs.index(r["config"])]
        for k, cp in enumerate(CHECKPOINTS):
            ours = float(r[f"{cp}_km"])
            rows.append({"row": f"{r['initial']}/{alt} km/{r['config']}", "checkpoint": cp,
                         "ours": ours, "paper": float(ref[k]), "ratio": _ratio(ours, ref[k])})
    return rows


def trn_rows(study, trajectory, paper=None, figures="trn_high"):
    """Pair the TRN study cells of ``trajectory`` with the paper's ``figures``:
    ``"trn_high"`` (Figs. 9-10) or ``"trn_low"`` (Figs. 11-12).

    Every cell of ``study`` on that trajectory is paired, in the study's order.
    """
    cells = [(r.cell.type, r.cell.schedule, r.cell.region, bool(r.feasible),
              float(r.required_sigma) if r.feasible else float(r.landing_error_perfect_m))
             for r in study.results if r.cell.trajectory == trajectory]
    return trn_cell_rows(cells, paper, figures)


def trn_cell_rows(cells, paper=None, figures="trn_high"):
    """Pair TRN cells ``(type, schedule, region, feasible, value)`` -- ``value`` the required
    accuracy (m or rad) of a feasible cell, else the perfect-instrument landing error (m) --
    with the paper's ``figures``; the rows of :func:`trn_rows`."""
    th = (paper or paper_results())[figures]
    rows = []
    for type_, schedule, region, feasible, ours in cells:
        p_feas, p_val = _parse_trn(th[type_][schedule][th["regions"].index(region)])
        match = feasible == p_feas
        unit = ("m" if type_ == "position" else "rad") if p_feas and match else \
            "m (perfect-instrument landing error)"
        rows.append({"row": f"{type_}/{schedule}", "checkpoint": region, "ours": ours,
                     "paper": p_val, "ratio": _ratio(ours, p_val) if match else None,
                     "ours_feasible": feasible, "paper_feasible": p_feas,
                     "feasibility_match": match, "unit": unit})
    return rows


@dataclass
class Comparison:
    """The three side-by-side tables of one scenario (lists of row dicts)."""

    scenario: str
    table5: list = field(default_factory=list)
    table6: list = field(default_factory=list)
    trn_high: list = field(default_factory=list)
    trn_low: list = field(default_factory=list)

    def to_json(self):
        return {"scenario": self.scenario, "table5": self.table5, "table6": self.table6,
                "trn_high": self.trn_high, "trn_low": self.trn_low, "scores": self.scores()}

    def scores(self):
        """Counts against the targets: Tables within +-25 %, TRN feasibility and factor 1.5."""
        def within(rows, lo, hi):
            return sum(1 for r in rows if r["ratio"] is not None and lo <= r["ratio"] <= hi)

        out = {}
        if self.table5:
            out["table5_within_25pct"] = [within(self.table5, 1 - TABLE_TOL, 1 + TABLE_TOL),
                                          len(self.table5)]
        if self.table6:
            out["table6_within_25pct"] = [within(self.table6, 1 - TABLE_TOL, 1 + TABLE_TOL),
                                          len(self.table6)]
        trn = self.trn_high + self.trn_low
        if trn:
            out["trn_feasibility_match"] = [sum(r["feasibility_match"] for r in trn), len(trn)]
            out["trn_within_factor_1p5"] = [within(trn, 1 / TRN_FACTOR, TRN_FACTOR), len(trn)]
        return out


def compare(scenario, table5=True, table6=True, trn=True, initials=("high", "low"),
            max_altitudes_km=None, regions=None, schedules=None, rtol=None):
    """Run the studies on ``scenario`` (a :class:`lunarnav.scenario.Scenario`) and pair them.

    ``table5``, ``table6``, ``trn`` select the studies; ``initials`` and ``max_altitudes_km``
    restrict the Table 6 rows, ``regions`` and ``schedules`` the TRN cells (default: all);
    ``rtol``: root-finding tolerance of the TRN study (default :data:`lincov.trn_study.RTOL`).
    """

    paper = paper_results()
    cmp = Comparison(scenario=scenario.name)
    if table5:
        cmp.table5 = table5_rows(studies.error_sources_study(scenario), paper)
    if table6:
        alts = studies.MAX_ALTITUDES_KM if max_altitudes_km is None else max_altitudes_km
        cmp.table6 = table6_rows(studies.sensor_config_study(scenario, initials, alts), paper)
    figures = TRN_FIGURES.get(scenario.trajectory.name)
    if trn and figures is not None:         # a trajectory of the paper's (not an imported one)
        study = trn_study.run_study(
            trajectories=[scenario], budgets=False,
            regions=trn_study.REGIONS if regions is None else regions,
            schedules=trn_study.SCHEDULES if schedules is None else schedules,
            rtol=trn_study.RTOL if rtol is None else rtol)
        setattr(cmp, figures, trn_rows(study, scenario.name, paper, figures))
    return cmp


def _flag(r):
    if r.get("feasibility_match") is False:
        return "feasibility differs"
    if r["ratio"] is None or not math.isfinite(r["ratio"]):
        return ""
    tol = (1 / TRN_FACTOR, TRN_FACTOR) if "feasibility_match" in r else \
        (1 - TABLE_TOL, 1 + TABLE_TOL)
    return "" if tol[0] <= r["ratio"] <= tol[1] else "off"


def frames(cmp):
    """pandas DataFrames of the three tables (with a ``flag`` column: off / feasibility)."""

    out = {}
    for name in ("table5", "table6", "trn_high", "trn_low"):
        rows = getattr(cmp, name)
        if rows:
            out[name] = pd.DataFrame([{**r, "flag": _flag(r)} for r in rows])
    return out


def write_outputs(cmp, out_dir, figure_format="png"):
    """Markdown and CSV of each table and one figure of the ratios (``figure_format``: png,
    svg or pdf); returns the paths."""

    os.makedirs(out_dir, exist_ok=True)
    paths = []
    fr = frames(cmp)
    titles = {"table5": "Table 5: navigation position error by source, 3-sigma (m)",
              "table6": "Table 6: navigation position error by sensor configuration, "
                        "3-sigma (km)",
              "trn_high": "Figs. 9-10: required TRN accuracy (m / rad) or perfect-instrument "
                          "landing error (m), high trajectory",
              "trn_low": "Figs. 11-12: required TRN accuracy (m / rad) or perfect-instrument "
                         "landing error (m), low trajectory"}
    parts = [f"# Comparison with the paper: {cmp.scenario}\n",
             "Ratio = ours / paper. flag: `off` outside +-25 % (tables) or a factor 1.5 (TRN); "
             "`feasibility differs` where one side meets the requirement and the other "
             "cannot.\n", "Scores: " + ", ".join(f"{k} {v[0]}/{v[1]}"
                                                  for k, v in cmp.scores().items()) + "\n"]
    for name, frame in fr.items():
        p = os.path.join(out_dir, f"{name}.csv")
        write_csv(frame, p)
        paths.append(p)
        cols = [c for c in ("row", "checkpoint", "ours", "paper", "ratio", "unit", "flag")
                if c in frame.columns]
        parts.append(f"## {titles[name]}\n\n" + markdown_table(frame[cols]))
    p = os.path.join(out_dir, "paper_comparison.md")
    atomic_write_text(p, "\n".join(parts))
    paths.append(p)
    p = os.path.join(out_dir, f"paper_comparison_ratios.{figure_format}")
    save_figure(plot_ratios(fr, cmp.scenario), p)
    paths.append(p)
    return paths


def plot_ratios(fr, title):
    """Ours / paper of every cell (``fr``: :func:`frames`), one axis per table, log scale,
    tolerance bands shaded; returns the Figure (no pyplot, no backend change)."""
    from matplotlib.figure import Figure  # here: matplotlib loads only when a figure is drawn

    fig = Figure(figsize=(11, 3.2 * len(fr)))
    axes = fig.subplots(len(fr), 1, squeeze=False)
    for ax, (name, frame) in zip(axes[:, 0], fr.items()):
        ratio = frame["ratio"].astype(float).to_numpy()
        x = np.arange(len(frame))
        tol = (1 / TRN_FACTOR, TRN_FACTOR) if name.startswith("trn_") else \
            (1 - TABLE_TOL, 1 + TABLE_TOL)
        ax.axhspan(*tol, color="tab:green", alpha=0.15)
        ax.axhline(1.0, color="k", lw=0.8)
        ok = np.isfinite(ratio)
        colors = ["tab:blue" if tol[0] <= v <= tol[1] else "tab:red" for v in ratio[ok]]
        ax.scatter(x[ok], ratio[ok], c=colors, s=14)
        if name.startswith("trn_"):
            bad = ~frame["feasibility_match"].to_numpy(bool)
            for xi in x[bad]:
                ax.axvline(xi, color="tab:red", ls=":", lw=1)
        ax.set_yscale("log")
        ax.set_xticks(x)
        ax.set_xticklabels([f"{r} {c}" for r, c in zip(frame["row"], frame["checkpoint"])],
                           rotation=90, fontsize=5)
        ax.set_ylabel("ours / paper")
        ax.set_title(f"{title}: {name}", fontsize=9)
        ax.grid(True, axis="y", which="both", alpha=0.3)
    fig.tight_layout()
    return fig


__all__ = ["Comparison", "compare", "paper_results", "table5_rows", "table6_rows", "trn_rows",
           "trn_cell_rows", "frames", "write_outputs", "plot_ratios", "TABLE_TOL", "TRN_FACTOR",
           "TRN_FIGURES"]
