"""Monte Carlo versus LinCov on one scenario: run (or reuse) both, compare, report.

:func:`validate` runs the Monte Carlo campaign (resuming or reusing a matching campaign
found in ``out_dir/mc``), runs LinCov on the same scenario, nominal and schedule up to the
same end time, lines both up on the common output times, and hands the arrays to
:func:`validation.compare.build_comparison` and :func:`validation.report.write_report`.

Compared outputs (LVLH axes of the nominal: downrange, cross-track, altitude; attitude in
body axes); the first two groups are the headline of the verdict:

=====================  ==============================  ===============================
output                 Monte Carlo column              LinCov block
=====================  ==============================  ===============================
``nav_pos_*``          ``err_dr``, ``err_cr``, ...     navigation error, position
``nav_vel_*``          ``err_vdr``, ...                navigation error, velocity
``nav_att_*``          ``err_att_x``, ...              navigation error, attitude
``rel_pos_*``          ``err_rel_dr``, ...             site-relative navigation error
``disp_pos_*``         ``disp_dr``, ...                truth dispersion, position
``disp_vel_*``         ``disp_vdr``, ...               truth dispersion, velocity
=====================  ==============================  ===============================
"""

import json
import os
import shlex
import time
import traceback

import numpy as np
import pyarrow.parquet as pq

from lincov.engine import LinCovResult, prepare, propagate_covariances
from lunarnav.constants import OMEGA_MOON
from lunarnav.io import atomic_write_text
from lunarnav.provenance import code_hash, nominal_provenance
from truth_sim.simulator import OUTPUT_GROUPS
from validation.campaign import (SCENARIO_FILE, CampaignError, check_outputs, keeps_residuals,
                                 kept_columns, package_versions, read_manifest, result_files,
                                 run_campaign, saturation_line, saturation_of, stored_records,
                                 touchdown_records)
from validation.compare import build_comparison, worst_runs
from validation.drivers import landing_drivers
from validation.executors import stop_fork_server
from validation.report import MAX_PLOTTED_RUNS, summary_json, write_report
from validation.residuals import InnovationRecorder, campaign_moments, check_residuals
from validation.samples import CampaignSamples
from validation.tails import requirement, tail_table
from validation.touchdown import distribution, lincov_prediction, table

_AX = ("downrange", "crosstrack", "altitude")
#: output name -> (Monte Carlo column, LinCov (what, column of sigma_lvlh))
OUTPUTS = {}
for _k, (_a, _mc) in enumerate(zip(_AX, ("dr", "cr", "alt"))):
    OUTPUTS[f"nav_pos_{_a}"] = (f"err_{_mc}", ("nav_error", _k))
    OUTPUTS[f"nav_vel_{_a}"] = (f"err_v{_mc}", ("nav_error", 3 + _k))
    OUTPUTS[f"nav_att_{'xyz'[_k]}"] = (f"err_att_{'xyz'[_k]}", ("nav_error", 6 + _k))
    OUTPUTS[f"rel_pos_{_a}"] = (f"err_rel_{_mc}", ("nav_error", 9 + _k))
    OUTPUTS[f"disp_pos_{_a}"] = (f"disp_{_mc}", ("dispersion", _k))
    OUTPUTS[f"disp_vel_{_a}"] = (f"disp_v{_mc}", ("dispersion", 3 + _k))
#: inertial position and velocity navigation errors (NEES against the onboard covariance)
PV_COLUMNS = ("err_r_x", "err_r_y", "err_r_z", "err_v_x", "err_v_y", "err_v_z")
#: Every Monte Carlo column the comparison reads.
COMPARED_COLUMNS = ("run", "t", *(col for col, _ in OUTPUTS.values()), *PV_COLUMNS)


def check_kept_outputs(outputs):
    """Refuse (:class:`validation.campaign.CampaignError`, naming ``--outputs``) output
    groups that leave out a column the comparison reads."""
    groups, _ = check_outputs(outputs)
    kept = set(kept_columns(groups)) | {"run"}
    missing = [c for c in COMPARED_COLUMNS if c not in kept]
    if missing:
        need = [g for g, cs in OUTPUT_GROUPS.items() if set(cs) & set(COMPARED_COLUMNS)]
        lack = [g for g in need if g not in (groups or ())]
        raise CampaignError(f"--outputs: validate compares the output groups {', '.join(need)}; "
                            f"{', '.join(lack)} would not be kept (add them to --outputs; "
                            "other groups are optional)")


def lincov_to(scenario, t_end=None, nominal=None, innovations=False):
    """LinCov result (histories) of ``scenario`` up to ``t_end`` (s; default landing).
    ``innovations``: also record each update's true and onboard innovation covariances
    (:class:`validation.residuals.InnovationRecorder`, the result's ``innovations``)."""
    t0 = time.perf_counter()
    nominal, sched, model, ticks = prepare(scenario, nominal)
    stop = None if t_end is None else int(round(t_end / sched.step))
    rec = InnovationRecorder(sched.meas_tick.size) if innovations else None
    out = propagate_covariances(model, sched, ticks, stop_tick=stop, on_update=rec)
    if rec is not None:
        out["innovations"] = rec
    out.pop("state")
    return LinCovResult(scenario=scenario, nominal=nominal, schedule=sched,
                        runtime_s=time.perf_counter() - t0, **out)


def rebuild_command(mc_dir, run, root_seed, t_end=None):
    """The ``lunarnav mc --only`` command that rebuilds one run of the campaign in
    ``mc_dir`` alone (from its stored effective scenario), bit-identical."""
    parts = ["lunarnav", "mc", "--scenario", os.path.join(mc_dir, SCENARIO_FILE), "--only",
             str(int(run)), "--seed", str(int(root_seed))]
    if t_end is not None:
        parts += ["--t-end", repr(float(t_end))]
    parts += ["--out", os.path.join(os.path.dirname(os.path.normpath(mc_dir)), f"run-{int(run)}")]
    return " ".join(shlex.quote(p) for p in parts)


def _plotted_runs(n, most):
    """Positions of the runs drawn in the error plots: at most ``most``, evenly spaced."""
    return np.unique(np.linspace(0, n - 1, min(n, most)).round().astype(int))


def _times_of(path):
    return pq.read_table(path, columns=["t"]).column("t").to_numpy()


def lincov_sigmas(res):
    """Per-output LinCov 1-sigma (T,) and the inertial position-velocity covariance (T, 6, 6)."""
    sig = {"nav_error": res.sigma_lvlh("nav_error"), "dispersion": res.sigma_lvlh("dispersion")}
    lc = {name: sig[what][:, k] for name, (_, (what, k)) in OUTPUTS.items()}
    return lc, res.nav_error[:, :6, :6]


def validate(scenario, out_dir, runs, root_seed, executor=None, t_end=None, force=False,
             progress=True, alpha=0.05, tol=0.10, requirement_m=None,
             release_executor=False, outputs=None, output_step=None, figure_format="png",
             _lincov_scenario=None):
    """Run the comparison and write the report into ``out_dir``.

    Returns ``(comparison, summary_dict, paths)``; the summary is the ``--json`` output.
    The verdict's rule is :func:`validation.compare.build_comparison`'s (one decision per
    campaign, family-wise level ``alpha``); ``requirement_m``: a landing requirement on the
    3-D site-relative navigation position error (m) checked at 99.73 % with 90 %
    confidence (:func:`validation.tails.requirement`).
    ``release_executor``: close ``executor`` once the campaign is flown, and stop the fork
    server, so that the memory of its workers and of the server's preloaded simulator is
    free while the comparison runs (the command line does).
    ``outputs`` / ``output_step``: what the campaign keeps
    (:func:`validation.campaign.run_campaign`); groups the comparison reads are required
    (:func:`check_kept_outputs`, before any run), and a coarser step compares at fewer times.
    ``figure_format``: the report's figures, png, svg or pdf.
    ``_lincov_scenario`` (tests only) gives LinCov a different scenario than the Monte
    Carlo, to show that the harness sees a modelling mismatch.
    """
    check_kept_outputs(outputs)
    t0 = time.perf_counter()
    mc_dir = os.path.join(out_dir, "mc")
    camp = run_campaign(scenario, mc_dir, root_seed, runs=runs, executor=executor, t_end=t_end,
                        force=force, progress=progress, outputs=outputs, output_step=output_step)
    if release_executor and executor is not None:
        executor.close()
        stop_fork_server()
    return compare_campaign(scenario, out_dir, root_seed, t_end, camp.get("wall_s"), t0,
                            alpha=alpha, tol=tol, requirement_m=requirement_m,
                            figure_format=figure_format, _lincov_scenario=_lincov_scenario)


class ComparisonFailed(RuntimeError):
    """The statistics failed after the campaign was flown: the campaign is kept; what was
    computed is in the output folder's ``summary.json`` and ``report.md``, the traceback in
    its ``comparison_error.txt``."""


def compare_campaign(scenario, out_dir, root_seed, t_end=None, mc_wall_s=None, t0=None,
                     alpha=0.05, tol=0.10, requirement_m=None, figure_format="png",
                     _lincov_scenario=None):
    """The comparison half of :func:`validate`: LinCov against the finished campaign in
    ``out_dir/mc`` (read in bounded memory, :class:`validation.samples.CampaignSamples`)
    and the report. Returns what :func:`validate` returns. ``mc_wall_s``: the campaign's
    wall time for the provenance; ``t0``: the ``time.perf_counter()`` at which the
    validation started (default now).

    Raises :class:`ComparisonFailed` (after writing what was computed) when the
    statistics or the report fail; the flown campaign in ``out_dir/mc`` is never touched,
    and the same command compares it again without flying. An ``OSError`` (a full disk, a
    read-only folder) passes through as it is: the command line names it (exit code 5)."""
    done = {}
    try:
        return _compare_campaign(scenario, out_dir, root_seed, t_end, mc_wall_s, t0, alpha,
                                 tol, requirement_m, figure_format, _lincov_scenario, done)
    except OSError:  # the environment (a full disk, a read-only folder): named by the CLI
        raise
    except Exception as exc:  # noqa: BLE001 -- any failure here must not lose the campaign
        raise _write_failure(out_dir, exc, done) from exc


def _write_failure(out_dir, exc, done):
    """Write the partial summary, a short report and the traceback; return the error."""
    os.makedirs(out_dir, exist_ok=True)
    tb = "".join(traceback.format_exception(exc))
    err = os.path.join(out_dir, "comparison_error.txt")
    atomic_write_text(err, tb)
    summary = {"verdict": "error", "error": f"{type(exc).__name__}: {exc}",
               "campaign": os.path.join(out_dir, "mc"), **done}
    atomic_write_text(os.path.join(out_dir, "summary.json"),
                      json.dumps(summary, default=str) + "\n")
    lines = ["# Monte Carlo versus LinCov validation report", "",
             "**Verdict: ERROR** (the comparison failed; the campaign is kept)", "",
             f"- error: `{type(exc).__name__}: {exc}`",
             f"- campaign: `{os.path.join(out_dir, 'mc')}` (complete, untouched)",
             f"- traceback: `{err}`"]
    lines += [f"- {k}: {v}" for k, v in done.items()]
    atomic_write_text(os.path.join(out_dir, "report.md"), "\n".join(lines) + "\n")
    return ComparisonFailed(
        f"the comparison failed after the campaign was flown ({type(exc).__name__}: {exc}); "
        f"the campaign in {os.path.join(out_dir, 'mc')} is kept, what was computed is in "
        f"{os.path.join(out_dir, 'summary.json')}, the traceback in {err}; the same command "
        "compares it again without flying")


def _columns():
    columns = {name: col for name, (col, _) in OUTPUTS.items()}
    columns.update({c: c for c in PV_COLUMNS})
    return columns


def lined_up(res, mc_dir):
    """LinCov (``res``) on the output times of the campaign in ``mc_dir``: ``(times, idx,
    sigmas, pv_cov, checkpoints)`` as :func:`validation.compare.build_comparison` takes
    them (``idx``: the times' indices in ``res``)."""
    files = result_files(mc_dir)
    if not files:
        raise ValueError(f"{mc_dir}: no successful run to compare")
    mc_t = np.unique(np.round(_times_of(files[0]), 6))
    common = res.t[np.isin(np.round(res.t, 6), mc_t)]
    idx = np.nonzero(np.isin(np.round(res.t, 6), np.round(common, 6)))[0]
    lc_all, pv_cov = lincov_sigmas(res)
    lc = {k: v[idx] for k, v in lc_all.items()}
    ev = res.nominal.events
    t_last = common[-1]
    checkpoints = {k: float(ev[k]) for k in ("pdi", "braking_end", "landing")}
    if checkpoints["landing"] > t_last + 1e-6:
        # shortened segment: the three checkpoints sit at a third, two thirds and the end
        checkpoints = {k: t_last * f for k, f in
                       (("pdi", 1 / 3), ("braking_end", 2 / 3), ("landing", 1.0))}
    return common, idx, lc, pv_cov[idx], checkpoints


def comparison_of(res, mc_dir, alpha=0.05, tol=0.10):
    """The :class:`validation.compare.Comparison` of the campaign in ``mc_dir`` against the
    LinCov result ``res``, exactly as :func:`compare_campaign` builds it, without the
    report (for many campaigns of one scenario, e.g. the verdict's calibration)."""
    common, _, lc, pv_cov, checkpoints = lined_up(res, mc_dir)
    with CampaignSamples(mc_dir, _columns(), common) as mc:
        return _build(mc, lc, common, checkpoints, pv_cov, alpha, tol)


def _build(mc, lc, times, checkpoints, pv_cov, alpha, tol):
    """validate's comparison of the open campaign samples ``mc`` (spreads about zero,
    NEES on the inertial position-velocity errors)."""
    return build_comparison(mc, lc, times, checkpoints, pv_errors=PV_COLUMNS, pv_cov=pv_cov,
                            about_zero=True, alpha=alpha, tol=tol)


def _compare_campaign(scenario, out_dir, root_seed, t_end, mc_wall_s, t0, alpha, tol,
                      requirement_m, figure_format, _lincov_scenario, done):
    t0 = time.perf_counter() if t0 is None else t0
    mc_dir = os.path.join(out_dir, "mc")
    with_residuals = keeps_residuals((read_manifest(mc_dir) or {}).get("outputs"))
    res = lincov_to(_lincov_scenario or scenario, t_end, innovations=with_residuals)
    common, idx, lc, pv_cov, checkpoints = lined_up(res, mc_dir)
    with CampaignSamples(mc_dir, _columns(), common) as mc:
        good, failed = mc.runs, mc.dropped
        done.update(runs=int(good.size), runs_failed=int(failed.size))
        comp = _build(mc, lc, common, checkpoints, pv_cov, alpha, tol)
        done.update(verdict_computed=comp.verdict, reasons=list(comp.reasons))
        plotted = [k for k in OUTPUTS if k.startswith(("nav_pos_", "nav_vel_", "disp_pos_"))]
        drawn = _plotted_runs(good.size, MAX_PLOTTED_RUNS)
        plots = {k: mc.rows(k, drawn) for k in plotted}
        at_cp = {k: {c: mc.block(k, s.index, s.index + 1)[:, 0]
                     for c, s in comp.checkpoints.items()}
                 for k in plotted + [k for k in OUTPUTS if k.startswith("rel_pos_")]}
    wall = time.perf_counter() - t0
    records = stored_records(mc_dir)
    sat = saturation_of(records)
    prov = {"scenario": scenario.name, "scenario_description": scenario.description,
            "scenario_hash": scenario.content_hash,
            "nominal": nominal_provenance(scenario), "root_seed": int(root_seed), "runs": int(good.size), "runs_failed": int(failed.size),
            "code_hash": code_hash(), "versions": package_versions(),
            "t_end_s": float(t_end) if t_end is not None else None,
            "mc_wall_s": mc_wall_s, "lincov_runtime_s": res.runtime_s,
            "validation_wall_s": wall, "throttle_saturation": saturation_line(
                sat, scenario.vehicle.throttle_saturation, good.size)}
    nav_lvlh = res.in_lvlh(res.nav_error)[idx]
    pos_cov = {"nav_pos": nav_lvlh[:, :3, :3],
               "disp_pos": res.in_lvlh(res.dispersion)[idx, :3, :3]}
    landing = np.stack([at_cp[f"nav_pos_{a}"]["landing"] for a in _AX], axis=1)
    worst = worst_runs(good, None, None, landing, run_nees=comp.run_nees)
    worst["command"] = [rebuild_command(mc_dir, k, root_seed, t_end) for k in worst["run"]]
    tails, req = _tails(comp, at_cp, nav_lvlh, requirement_m)
    resid = _residuals(res, mc_dir, alpha) if with_residuals else None
    touchdown = _touchdown(res, records, good, comp)
    disp = np.stack([at_cp[f"disp_pos_{a}"]["landing"] for a in _AX], axis=1)
    drivers = landing_drivers(mc_dir, out_dir, good, landing, disp,
                              comp.checkpoints["landing"].time) or ((), (), None)
    paths = write_report(comp, out_dir, prov, mc_runs_for_plots=plots, position_cov=pos_cov,
                         worst=worst, checkpoint_samples=at_cp, tails=tails, requirement=req,
                         residuals=resid, touchdown=touchdown,
                         extra_sections=drivers[0], figures=drivers[1],
                         figure_format=figure_format, extra_summary={"saturated_runs": sat})
    if drivers[2] is not None:
        paths["dispersions.parquet"] = drivers[2]
    summary = summary_json(comp, tails=tails, requirement=req, residuals=resid,
                           touchdown=touchdown)
    summary["runs_failed"] = int(failed.size)
    summary["saturated_runs"] = sat
    summary["wall_s"] = wall
    return comp, summary, paths


def _touchdown(res, records, good, comp):
    """``(distribution, table)`` of the touchdown of the compared runs beside LinCov at the
    nominal landing (:mod:`validation.touchdown`); None when no run touched down."""
    keep = set(int(k) for k in good)
    values, t_land = touchdown_records([r for r in records if int(r["index"]) in keep])
    if t_land is None:
        return None
    dist = distribution(values, t_land)
    lc = None
    if abs(comp.checkpoints["landing"].time - t_land) < 1e-6 + res.schedule.step:
        k = res.index_at(t_land)
        nom = res.nominal
        j = int(np.argmin(np.abs(nom.t - t_land)))
        lc = lincov_prediction(res, k, nom.v_i[j], nom.r_i[j], OMEGA_MOON)
    return dist, table(dist, lc)


def _residuals(res, mc_dir, alpha):
    """The filter residual check (:mod:`validation.residuals`) of the campaign in
    ``mc_dir`` against the LinCov result ``res`` (run with ``innovations``)."""
    sched = res.schedule
    mom = campaign_moments(mc_dir, sched.meas_tick * sched.step, sched.meas_sensor)
    return check_residuals(mom, res.innovations, alpha)


def _tails(comp, at_cp, nav_lvlh, requirement_m):
    """The tail table at the checkpoints and the requirement (None without one)."""
    samples = {c: {k: v[c] for k, v in at_cp.items()} for c in comp.checkpoints}
    covs = {c: {"nav_pos": nav_lvlh[s.index, :3, :3], "rel_pos": nav_lvlh[s.index, 9:12, 9:12]}
            for c, s in comp.checkpoints.items()}
    req = None
    if requirement_m is not None:
        rel = np.stack([at_cp[f"rel_pos_{a}"]["landing"] for a in _AX], axis=1)
        req = requirement(rel, requirement_m, covs["landing"]["rel_pos"])
    return tail_table(samples, covs), req
