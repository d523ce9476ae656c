"""Monte Carlo check of one TRN requirement cell: does the nonlinear closed loop reach the
landing accuracy LinCov promises at the required TRN accuracy?

:mod:`lincov.trn_study` finds, for each trajectory, TRN type, region and schedule, the
TRN accuracy that gives a landing relative navigation error of 100 m 3-sigma in LinCov.
That is a linear result: with a coarse instrument the onboard filter may be far from its
linear regime (an angles fix at a few hundred metres' range with tens of metres of
position error), and then the Monte Carlo's error is larger than LinCov's. :func:`check_cell`
flies the cell's scenario at that accuracy through the validation harness
(:func:`validation.harness.validate`, whose report lands in ``out_dir``) and compares the
landing relative navigation error (LVLH downrange, cross-track, altitude) with LinCov:

* ``confirmed``: every component's Monte Carlo sigma shown within +-10 % of LinCov's;
* ``lincov optimistic`` / ``lincov conservative``: a component shown outside 10 %, the
  Monte Carlo larger / smaller (a "cannot trust this cell" answer);
* ``inconclusive``: neither shown (too few runs); ``runs_to_resolve`` then gives the
  campaign size that would resolve the observed ratios (docs/validation.md, "Campaign sizing").

The 3-sigma root-sum-square of the three components (sigmas about zero, the harness's
convention) is reported with the 95 % bounds of its components combined (a conservative
range, not an exact interval of the sum).
"""

import math
import os

from lincov import trn_study as ts
from lunarnav.errors import InputError
from lunarnav.io import atomic_write_json
from lunarnav.scenario import load_scenario
from validation.harness import validate
from validation.statistics import runs_to_resolve

#: The compared outputs: relative (to the site) navigation position error, LVLH.
REL_OUTPUTS = ("rel_pos_downrange", "rel_pos_crosstrack", "rel_pos_altitude")
RESULT_FILE = "trn_check.json"


def landing_rows(comparison):
    """The comparison rows of :data:`REL_OUTPUTS` at the landing checkpoint."""
    t = comparison.table
    rows = t[(t["checkpoint"] == "landing") & t["output"].isin(REL_OUTPUTS)]
    return rows.set_index("output").loc[list(REL_OUTPUTS)]


def verdict_of(rows):
    """``confirmed`` / ``lincov optimistic`` / ``lincov conservative`` / ``inconclusive``."""
    if bool(rows["equivalent"].all()):
        return "confirmed"
    out = rows[rows["outside"].astype(bool)]
    if len(out):
        return "lincov optimistic" if float(out["ratio"].max()) > 1.0 else "lincov conservative"
    return "inconclusive"


def _runs_to_resolve(rows):
    """Runs that would resolve every undecided component at its observed ratio (None if
    all are resolved or a ratio sits on a band edge)."""
    open_rows = rows[~(rows["equivalent"].astype(bool) | rows["outside"].astype(bool))]
    if not len(open_rows):
        return None
    need = [runs_to_resolve(float(r), about_zero=True) for r in open_rows["ratio"]]
    return None if any(n is None for n in need) else int(max(need))


def check_cell(trajectory, type_, region, schedule, out_dir, runs=500, seed=21, sigma=None,
               executor=None, progress=True, requirement_m=None, overrides=None,
               figure_format="png"):
    """Monte Carlo check of one cell at its required TRN accuracy (or at ``sigma``).

    Parameters
    ----------
    trajectory : shipped scenario name or path (the study's base)
    type_, region, schedule : the cell (:data:`lincov.trn_study.TRN_TYPES`, ``REGIONS``,
        ``SCHEDULES``)
    out_dir : folder of the validation report, the campaign (``out_dir/mc``, resumable) and
        :data:`RESULT_FILE`
    runs, seed : Monte Carlo size and root seed
    sigma : TRN accuracy to fly (m or rad); default the cell's required accuracy (solved)
    executor : a :class:`validation.executors.Executor` (default serial)
    requirement_m : landing requirement of the solve (default the study's 100 m)
    overrides : optional ``{dotted key: value}`` applied to the trajectory's scenario
        (:meth:`lunarnav.scenario.Scenario.with_overrides`, the file's units)
    figure_format : the report's figures: png, svg or pdf

    Returns
    -------
    dict: the cell, ``sigma``, ``lincov_3sigma_m``, ``mc_3sigma_m`` and its combined
    component bounds ``mc_3sigma_bounds_m``, per-component ``components`` (sigma MC,
    sigma LinCov, ratio and its interval, status), ``verdict``, ``runs``, ``runs_failed`` and ``report``.
    """
    ts.check_choice("type", type_, ts.TRN_TYPES)
    ts.check_choice("region", region, ts.REGIONS)
    ts.check_choice("schedule", schedule, ts.SCHEDULES)
    if sigma is not None:
        sigma = ts.check_sigma(sigma)
    if int(runs) < 2:
        raise InputError(f"runs must be >= 2 for a comparison, got {runs}")
    base = load_scenario(trajectory)
    if overrides:
        base = base.with_overrides(overrides)
    study = ts.TrajectoryStudy(base, regions=(region,), budget=False)
    if sigma is None:
        req = ts.REQUIREMENT_M if requirement_m is None else float(requirement_m)
        res = study.solve(type_, region, schedule, requirement_m=req)
        if not res.feasible:
            raise ts.TrnStudyError(
                f"{trajectory}/{type_}/{region}/{schedule} cannot meet {req:g} m (a perfect "
                f"instrument gives {res.landing_error_perfect_m:.1f} m); pass sigma to fly "
                "another accuracy")
        sigma = res.required_sigma
    lincov_3 = study.landing_error(type_, region, schedule, sigma)
    scenario = study.scenario_for(type_, region, schedule, sigma)
    comp, summary, _ = validate(scenario, out_dir, int(runs), int(seed), executor=executor,
                                progress=progress,
                                requirement_m=ts.REQUIREMENT_M if requirement_m is None
                                else float(requirement_m), figure_format=figure_format)
    rows = landing_rows(comp)

    def rss3(col):
        return float(3.0 * math.sqrt(float((rows[col] ** 2).sum())))

    out = {
        "trajectory": str(trajectory), "type": type_, "region": region, "schedule": schedule,
        "sigma": float(sigma), "sigma_unit": ts.SIGMA_UNITS[type_],
        "lincov_3sigma_m": lincov_3, "lincov_3sigma_harness_m": rss3("sigma_lc"),
        "mc_3sigma_m": rss3("sigma_mc"),
        "mc_3sigma_bounds_m": [rss3("sigma_mc_lo"), rss3("sigma_mc_hi")],
        "components": {name: {"sigma_mc": float(r.sigma_mc), "sigma_lc": float(r.sigma_lc),
                              "ratio": float(r.ratio), "ratio_ci": [float(r.ratio_lo),
                                                                    float(r.ratio_hi)],
                              "equivalent": bool(r.equivalent), "outside": bool(r.outside)}
                       for name, r in rows.iterrows()},
        "verdict": verdict_of(rows), "runs": int(summary["runs"]),
        "runs_failed": int(summary["runs_failed"]), "seed": int(seed),
        "runs_to_resolve": _runs_to_resolve(rows),
        "tails_landing": [r for r in summary["tails"] or [] if r["checkpoint"] == "landing"],
        "requirement": summary["requirement"],
        "report": os.path.join(out_dir, "report.md"),
    }
    atomic_write_json(os.path.join(out_dir, RESULT_FILE), out)
    return out


def format_check(res):
    """A few lines of text for the command line."""
    lines = [f"{res['trajectory']} / {res['type']} TRN / region {res['region']} / "
             f"{res['schedule']}: sigma {res['sigma']:.4g} {res['sigma_unit']}, {res['runs']} runs",
             f"  landing relative navigation error, 3-sigma: LinCov {res['lincov_3sigma_m']:.1f} m,"
             f" Monte Carlo {res['mc_3sigma_m']:.1f} m (components' 95 % bounds "
             f"{res['mc_3sigma_bounds_m'][0]:.1f}-{res['mc_3sigma_bounds_m'][1]:.1f} m)"]
    for name, c in res["components"].items():
        lines.append(f"  {name:<20s} MC/LinCov {c['ratio']:.3f} "
                     f"[{c['ratio_ci'][0]:.3f}, {c['ratio_ci'][1]:.3f}]")
    more = ""
    if res.get("runs_to_resolve"):
        more = f" (about {res['runs_to_resolve']} runs would resolve the observed ratios)"
    for r in res.get("tails_landing", []):
        if r["quantity"] == "rel_pos_3d" and r["p"] == max(t["p"] for t in res["tails_landing"]):
            hi = "inf" if r["mc_hi"] is None else f"{r['mc_hi']:.1f}"
            lines.append(f"  tail: {100 * r['p']:g} % of the landing relative error: MC "
                         f"{r['mc']:.1f} m [{r['mc_lo']:.1f}, {hi}], LinCov {r['lincov']:.1f} m "
                         f"({r['statement']})")
    if res.get("requirement"):
        lines.append(f"  {res['requirement']['statement']}")
    lines.append(f"  verdict: {res['verdict']}{more}; report: {res['report']}")
    return "\n".join(lines)
