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

import os
import shlex
import time

import numpy as np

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
#: the campaign columns the comparison reads
MC_COLUMNS = ("run", "t") + tuple(col for col, _ in OUTPUTS.values()) + PV_COLUMNS


def lincov_to(scenario, t_end=None, nominal=None):
    """LinCov result (histories) of ``scenario`` up to ``t_end`` (s; default landing)."""
    from lincov.engine import LinCovResult, prepare, propagate_covariances

    t0 = time.perf_counter()
    nominal, sched, model, ticks = prepare(scenario, nominal)
    stop = None if t_end is None else int(round(t_end / sched.step))
    out = propagate_covariances(model, sched, ticks, stop_tick=stop)
    out.pop("state")
    return LinCovResult(scenario=scenario, nominal=nominal, schedule=sched,
                        runtime_s=time.perf_counter() - t0, **out)


def rebuild_command(mc_dir, run, root_seed, t_end=None):
    """The ``lunarnav mc --only`` command that rebuilds one run of the campaign in
    ``mc_dir`` alone (from its stored effective scenario), bit-identical."""
    from validation.campaign import SCENARIO_FILE

    parts = ["lunarnav", "mc", "--scenario", os.path.join(mc_dir, SCENARIO_FILE), "--only",
             str(int(run)), "--seed", str(int(root_seed))]
    if t_end is not None:
        parts += ["--t-end", repr(float(t_end))]
    parts += ["--out", os.path.join(os.path.dirname(os.path.normpath(mc_dir)), f"run-{int(run)}")]
    return " ".join(shlex.quote(p) for p in parts)


def mc_arrays(results, times):
    """Per-output (N, T) arrays of the successful runs on the common ``times``.

    ``results``: the campaign's tidy DataFrame (``run``, ``t`` and the simulator's output
    columns). Runs that did not reach every time are left out (failed runs).
    """
    df = results.sort_values(["run", "t"])
    runs = np.unique(df["run"].to_numpy())
    t_all = df["t"].to_numpy()
    keep = np.isin(np.round(t_all, 6), np.round(times, 6))
    df = df[keep]
    counts = df.groupby("run").size()
    good = counts.index[counts.to_numpy() == times.size].to_numpy()
    df = df[df["run"].isin(good)]
    n = good.size
    out = {}
    for name, (col, _) in OUTPUTS.items():
        out[name] = df[col].to_numpy().reshape(n, times.size)
    pv = np.stack([df[c].to_numpy().reshape(n, times.size)
                   for c in PV_COLUMNS],
                  axis=2)
    return out, pv, good, np.setdiff1d(runs, good)


def lincov_sigmas(res):
    """Per-output LinCov 1-sigma (T,) and the inertial position-velocity covariance (T, 6, 6)."""
    sig = {"nav_error": res.sigma_lvlh("nav_error"), "dispersion": res.sigma_lvlh("dispersion")}
    lc = {name: sig[what][:, k] for name, (_, (what, k)) in OUTPUTS.items()}
    return lc, res.nav_error[:, :6, :6]


def validate(scenario, out_dir, runs, root_seed, executor=None, t_end=None, force=False,
             progress=True, alpha=0.05, tol=0.10, multiplicity="bonferroni",
             _lincov_scenario=None):
    """Run the comparison and write the report into ``out_dir``.

    Returns ``(comparison, summary_dict, paths)``; the summary is the ``--json`` output.
    ``multiplicity``: Bonferroni by default, because the comparisons at neighbouring output
    times are strongly correlated (one sampling fluctuation of the initial draws persists
    along the whole trajectory), which the binomial allowance assumes away.
    ``_lincov_scenario`` (tests only) gives LinCov a different scenario than the Monte
    Carlo, to show that the harness sees a modelling mismatch.
    """
    from lunarnav.provenance import code_hash
    from validation.campaign import load_results, package_versions, run_campaign
    from validation.compare import build_comparison, worst_runs
    from validation.report import summary_json, write_report

    t0 = time.perf_counter()
    mc_dir = os.path.join(out_dir, "mc")
    camp = run_campaign(scenario, mc_dir, root_seed, runs=runs, executor=executor, t_end=t_end,
                        force=force, progress=progress)
    results = load_results(mc_dir, columns=MC_COLUMNS)
    res = lincov_to(_lincov_scenario or scenario, t_end)
    mc_t = np.unique(results["t"].to_numpy())
    common = res.t[np.isin(np.round(res.t, 6), np.round(mc_t, 6))]
    idx = np.nonzero(np.isin(np.round(res.t, 6), np.round(common, 6)))[0]
    mc, pv, good, failed = mc_arrays(results, common)
    lc_all, pv_cov = lincov_sigmas(res)
    lc = {k: v[idx] for k, v in lc_all.items()}
    ev = res.nominal.events
    t_last = common[-1]
    checkpoints = {k: float(ev[k]) for k in ("pdi", "braking_end", "landing")}
    if checkpoints["landing"] > t_last + 1e-6:
        # shortened segment: the three checkpoints sit at a third, two thirds and the end
        checkpoints = {k: t_last * f for k, f in
                       (("pdi", 1 / 3), ("braking_end", 2 / 3), ("landing", 1.0))}
    comp = build_comparison(mc, lc, common, checkpoints, pv_errors=pv, pv_cov=pv_cov[idx],
                            about_zero=True, alpha=alpha, tol=tol, multiplicity=multiplicity)
    wall = time.perf_counter() - t0
    prov = {"scenario": scenario.name, "scenario_hash": scenario.content_hash,
            "root_seed": int(root_seed), "runs": int(good.size), "runs_failed": int(failed.size),
            "code_hash": code_hash(), "versions": package_versions(),
            "t_end_s": float(t_end) if t_end is not None else None,
            "mc_wall_s": camp.get("wall_s"), "lincov_runtime_s": res.runtime_s,
            "validation_wall_s": wall}
    plots = {k: mc[k] for k in OUTPUTS if k.startswith(("nav_pos_", "nav_vel_", "disp_pos_"))}
    pos_cov = {"nav_pos": res.in_lvlh(res.nav_error)[idx, :3, :3],
               "disp_pos": res.in_lvlh(res.dispersion)[idx, :3, :3]}
    j_land = comp.checkpoints["landing"].index
    landing = np.stack([mc[f"nav_pos_{a}"][:, j_land] for a in _AX], axis=1)
    worst = worst_runs(good, pv, pv_cov[idx], landing)
    worst["command"] = [rebuild_command(mc_dir, k, root_seed, t_end) for k in worst["run"]]
    paths = write_report(comp, out_dir, prov, mc_runs_for_plots=plots, position_cov=pos_cov,
                         worst=worst)
    summary = summary_json(comp)
    summary["runs_failed"] = int(failed.size)
    summary["wall_s"] = wall
    return comp, summary, paths
