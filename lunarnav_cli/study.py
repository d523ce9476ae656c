"""``lunarnav study``: the paper's analyses.

* ``error-sources``: navigation position error by error source ("Table 5" design);
* ``sensor-config``: navigation position error by sensor configuration ("Table 6" design);
* ``trn-requirements``: required TRN instrument accuracy (Section VI);
* ``trn-check``: Monte Carlo check of one TRN cell at its required accuracy;
* ``paper-comparison``: Tables 5-6 and Figs. 9-12 side by side with the paper.

Only the argument parsers live at module level: the models load when a study runs.
"""

# Imports inside functions: the command line loads only what the command it runs needs,
# so that `lunarnav --help` and a bad option answer at once.

import os

from lunarnav_cli._common import (add_command, add_figure_format_arg, add_max_failed_arg,
                                  add_no_fail_arg, add_scenario_args, add_set_arg,
                                  add_workers_arg, figure_file, load_from_args, max_failed_of,
                                  nonneg_int, out_dir, parse_sets, print_json,
                                  runs_failed_code, verdict_code, workers_of)
from lunarnav.cores import default_workers
from lunarnav.errors import InputError
from lunarnav_cli._log import add_progress_args, progress_of


def add_parser(subparsers):
    p = add_command(subparsers, "study", "the paper's studies (error sources, sensors, TRN)",
                    "Run one of the paper's analysis designs.",
                    ["lunarnav study error-sources --scenario high",
                     "lunarnav study trn-requirements --out out/trn"])
    sub = p.add_subparsers(dest="study", metavar="STUDY")
    sub.required = True
    es = add_command(sub, "error-sources", "navigation error by error source (Table 5 design)",
                     "Navigation position error 3-sigma at PDI, end of braking and landing, one "
                     "row per error source, altimeter and velocimeter off.",
                     "lunarnav study error-sources --scenario high --json")
    add_scenario_args(es, "out/study-error-sources-<scenario>")
    add_figure_format_arg(es)
    es.set_defaults(func=run_error_sources)
    cfg = add_command(sub, "sensor-config", "navigation error by sensor configuration "
                                            "(Table 6 design)",
                      "Navigation position error (km, 3-sigma) for cumulative sensor "
                      "configurations, altimeter/velocimeter maximum altitudes 120, 20, 2 km and "
                      "HIGH/LOW initial errors.",
                      "lunarnav study sensor-config --scenario low --out out/table6-low")
    add_scenario_args(cfg, "out/study-sensor-config-<scenario>")
    add_workers_arg(cfg, "LinCov runs")
    add_figure_format_arg(cfg)
    cfg.set_defaults(func=run_sensor_config)
    _add_trn_parser(sub)
    _add_trn_check_parser(sub)
    _add_paper_parser(sub)
    p.set_defaults(func=lambda args: p.print_help() or 2)
    return p


def _add_trn_parser(sub):
    p = add_command(
        sub, "trn-requirements", "required TRN instrument accuracy (Section VI, Figs. 9-12)",
        "For each trajectory, TRN type (position, angles), operating region I-V and schedule "
        "(one measurement at the region start, every 30 s, every 10 s), the TRN accuracy giving "
        "a landing relative navigation error of 100 m 3-sigma, or 'cannot meet' with the "
        "landing error of a perfect instrument. Writes the grids (CSV, Markdown, a figure) and the "
        "budgets of the feasible every-10-s cells. --set and --nominal apply to every trajectory.",
        ["lunarnav study trn-requirements --out out/trn",
         "lunarnav study trn-requirements --trajectories high --types position --regions II "
         "--set sensors.altimeter.max_altitude_km=2",
         "lunarnav study trn-requirements --monte-carlo --trajectories high --types angles "
         "--regions III --schedules 10s --runs 500 --seed 3 --out out/trn-mc"])
    add_set_arg(p)
    p.add_argument("--out", default=None, help="output directory (default: out/study-trn)")
    p.add_argument("--json", action="store_true", help="print the cells as JSON on stdout")
    p.add_argument("--trajectories", default=None,
                   help="comma-separated scenario names or paths (default: high,low)")
    p.add_argument("--types", default=None,
                   help="comma-separated TRN types (default: position,angles)")
    p.add_argument("--regions", default=None,
                   help="comma-separated regions (default: I,II,III,IV,V)")
    p.add_argument("--schedules", default=None,
                   help="comma-separated schedules (default: start,30s,10s)")
    p.add_argument("--requirement-m", type=float, default=None,
                   help="landing relative navigation error requirement, m 3-sigma (default 100)")
    p.add_argument("--rtol", type=float, default=None,
                   help="relative convergence of the root finding (default 0.005; with "
                        "--monte-carlo, of the Monte Carlo's: default 0.01)")
    add_workers_arg(p, "trajectories (with --monte-carlo: the runs)")
    p.add_argument("--no-plots", action="store_true", help="skip the figures")
    add_figure_format_arg(p)
    mc = p.add_argument_group(
        "Monte Carlo", "--monte-carlo solves each LinCov-feasible cell with the nonlinear "
        "closed loop: the accuracy at which the Monte Carlo 3-sigma landing relative "
        "navigation error meets the requirement, with a confidence interval, LinCov's, their "
        "ratio and a verdict (validation.trn_mc). Resumable: rerun the same command.")
    mc.add_argument("--monte-carlo", dest="monte_carlo", action="store_true",
                    help="solve the cells with the Monte Carlo (see above)")
    mc.add_argument("--runs", default=None, help="Monte Carlo runs per trial (default 1000)")
    mc.add_argument("--seed", default=None, help="root seed (default 0)")
    mc.add_argument("--max-trials", dest="max_trials", default=None,
                    help="root-finding trials per cell, at most (default 8)")
    mc.add_argument("--force", action="store_true",
                    help="replace a Monte Carlo study of other inputs in --out")
    add_progress_args(mc, "progress lines")
    add_max_failed_arg(mc)
    from validation.dask_executor import add_cli_options

    add_cli_options(mc)
    p.set_defaults(func=run_trn_requirements)
    return p


def _add_trn_check_parser(sub):
    p = add_command(
        sub, "trn-check", "Monte Carlo check of one TRN requirement cell",
        "Solve one cell of the TRN requirement study (or take --sigma), fly its scenario at "
        "that accuracy through the Monte Carlo validation harness and compare the landing "
        "relative navigation error with LinCov: confirmed (exit 0), lincov optimistic / "
        "conservative (exit 1 unless --no-fail), or inconclusive (exit 0, with a warning).",
        "lunarnav study trn-check --trajectory high --type angles --region II --schedule 10s")
    p.add_argument("--trajectory", required=True, help="high, low or a scenario TOML path")
    add_set_arg(p)
    p.add_argument("--type", dest="trn_type", required=True, help="position or angles")
    p.add_argument("--region", required=True, help="I, II, III, IV or V")
    p.add_argument("--schedule", required=True, help="start, 30s or 10s")
    p.add_argument("--sigma", type=float, default=None,
                   help="TRN accuracy to fly, m (position) or rad (angles); default the "
                        "cell's required accuracy")
    p.add_argument("--runs", default="500", help="Monte Carlo runs (default 500)")
    p.add_argument("--seed", default="21", help="root seed (default 21)")
    p.add_argument("--workers", default=None,
                   help="worker processes (default: the cores this process may run on, its "
                        "CPU affinity)")
    p.add_argument("--out", default=None,
                   help="output directory (default out/trn-check-<traj>-<type>-<region>-<schedule>)")
    add_progress_args(p)
    add_max_failed_arg(p)
    add_no_fail_arg(p)
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    add_figure_format_arg(p)
    p.set_defaults(func=run_trn_check)
    return p


def _add_paper_parser(sub):
    p = add_command(
        sub, "paper-comparison", help="Tables 5-6 and Figs. 9-12 beside the paper's values",
        description="Run the error-sources (Table 5), sensor-config (Table 6) and TRN "
                    "requirement (the scenario's trajectory: Figs. 9-10 high, 11-12 low) "
                    "studies on one scenario and write them beside the paper's published values: ours, "
                    "paper, ratio (Markdown and CSV per table, one figure of the ratios). "
                    "Explanations of the differences: docs/paper_reproduction.md.",
        examples=["lunarnav study paper-comparison --scenario high --out out/paper",
                  "lunarnav study paper-comparison --scenario high-paper --json",
                  "lunarnav study paper-comparison --scenario low-paper --out out/paper-low"])
    add_scenario_args(p, "out/paper-comparison-<scenario>")
    add_figure_format_arg(p)
    p.set_defaults(func=run_paper_comparison)
    return p


def run_paper_comparison(args):
    from lincov import paper

    sc = load_from_args(args)
    cmp = paper.compare(sc)
    out = out_dir(args, os.path.join("out", f"paper-comparison-{sc.name}"))
    paper.write_outputs(cmp, out, args.figure_format)
    if args.json:
        print_json(cmp.to_json())
    else:
        print(open(os.path.join(out, "paper_comparison.md"), encoding="utf-8").read(), end="")
        print(f"written to {out}/")
    return 0


def run_trn_check(args):
    from lincov import trn_study as ts
    ts.check_choice("type", args.trn_type, ts.TRN_TYPES)
    ts.check_choice("region", args.region, ts.REGIONS)
    ts.check_choice("schedule", args.schedule, ts.SCHEDULES)
    if args.sigma is not None:
        ts.check_sigma(args.sigma, "--sigma")
    runs = nonneg_int(args.runs, "--runs")
    if runs < 2:
        raise InputError(f"--runs must be >= 2 for a comparison, got {runs}")
    seed = nonneg_int(args.seed, "--seed")
    if args.workers is None:
        workers = default_workers()
    else:
        workers = nonneg_int(args.workers, "--workers")
    if workers < 1:
        raise InputError("--workers must be >= 1")
    max_failed = max_failed_of(args)
    overrides = parse_sets(args.set)
    from lunarnav.scenario import available_scenarios

    if not os.path.exists(args.trajectory) and args.trajectory not in available_scenarios():
        raise InputError(f"--trajectory: {args.trajectory!r} is neither a shipped scenario "
                         f"({', '.join(available_scenarios())}) nor an existing file")
    from validation.executors import LocalProcessExecutor, limit_threads
    from validation.trn_check import check_cell, format_check

    limit_threads()
    name = os.path.splitext(os.path.basename(args.trajectory))[0]
    out = args.out or os.path.join(
        "out", f"trn-check-{name}-{args.trn_type}-{args.region}-{args.schedule}")
    trajectory = args.trajectory
    if args.nominal:
        from lunarnav.scenario import load_scenario
        from trajectory.importer import with_nominal

        trajectory = with_nominal(load_scenario(trajectory), args.nominal)
    with LocalProcessExecutor(workers, preload=("truth_sim.preload", "validation.campaign")) as ex:
        ex.start()
        res = check_cell(trajectory, args.trn_type, args.region, args.schedule, out,
                         runs=runs, seed=seed, sigma=args.sigma, executor=ex,
                         progress=progress_of(args), overrides=overrides,
                         figure_format=args.figure_format)
    if args.json:
        print_json(res)
    else:
        print(format_check(res))
    total = res["runs"] + res["runs_failed"]
    return (runs_failed_code("study trn-check", res["runs_failed"], total, max_failed)
            or verdict_code("study trn-check", res["verdict"], args.no_fail))


def run_trn_requirements(args):
    from lincov import trn_study as ts

    def pick(text, default):
        return default if text is None else tuple(x.strip() for x in str(text).split(",")
                                                  if x.strip())

    workers = workers_of(args)
    mc_only = [o for o, v in (("--runs", args.runs), ("--seed", args.seed),
                              ("--max-trials", args.max_trials), ("--force", args.force),
                              ("--scheduler", args.scheduler), ("--dask-local", args.dask_local))
               if v not in (None, False)]
    if mc_only and not args.monte_carlo:
        raise InputError(f"{', '.join(mc_only)}: only with --monte-carlo")
    out = args.out or os.path.join("out", "study-trn-mc" if args.monte_carlo else "study-trn")
    trajectories = pick(args.trajectories, ts.TRAJECTORIES)
    if args.set or args.nominal:
        trajectories = tuple(load_from_args(args, name=t) for t in trajectories)
    if args.monte_carlo:
        return _run_trn_mc(args, trajectories, pick, workers, out)
    study = ts.run_study(
        trajectories=trajectories, types=pick(args.types, ts.TRN_TYPES),
        regions=pick(args.regions, ts.REGIONS), schedules=pick(args.schedules, ts.SCHEDULES),
        requirement_m=ts.REQUIREMENT_M if args.requirement_m is None else args.requirement_m,
        rtol=ts.RTOL if args.rtol is None else args.rtol, budgets=True, workers=workers)
    ts.write_outputs(study, out, plots=not args.no_plots, workers=workers,
                     figure_format=args.figure_format)
    if args.json:
        print_json(study.to_json())
    else:
        trajs = []
        for r in study.results:
            if r.cell.trajectory not in trajs:
                trajs.append(r.cell.trajectory)
        for typ in ts.TRN_TYPES:
            for tr in trajs:
                if any(r.cell.type == typ and r.cell.trajectory == tr for r in study.results):
                    print(ts.grid_markdown(study, tr, typ))
        print(f"{len(study.results)} cells in {study.wall_s:.1f} s; written to {out}/")
    return 0


def _run_trn_mc(args, trajectories, pick, workers, out):
    from lincov import trn_study as ts
    from validation import trn_mc
    from validation.dask_executor import executor_from_options
    from validation.executors import limit_threads

    runs = nonneg_int(args.runs or "1000", "--runs")
    if runs < 10:
        raise InputError(f"--runs must be >= 10 for a Monte Carlo requirement, got {runs}")
    seed = nonneg_int(args.seed or "0", "--seed")
    max_trials = nonneg_int(args.max_trials or "8", "--max-trials")
    if max_trials < 2:
        raise InputError(f"--max-trials must be >= 2, got {max_trials}")
    rtol = trn_mc.RTOL if args.rtol is None else args.rtol
    if not 0.0 < rtol < 0.5:
        raise InputError(f"--rtol: expected a relative tolerance in (0, 0.5), got {rtol}")
    max_failed = max_failed_of(args)
    req = ts.REQUIREMENT_M if args.requirement_m is None else args.requirement_m
    types = ts._as_tuple(pick(args.types, ts.TRN_TYPES), ts.TRN_TYPES, "--types")
    regions = ts._as_tuple(pick(args.regions, ts.REGIONS), ts.REGIONS, "--regions")
    schedules = ts._as_tuple(pick(args.schedules, ts.SCHEDULES), ts.SCHEDULES, "--schedules")
    if args.scheduler is not None and not args.shared_fs:
        raise InputError("--scheduler: the Monte Carlo requirement's workers read the runs' "
                         "states from --out; pass --shared-fs (a file system they share)")
    limit_threads()
    with executor_from_options(args, workers or default_workers()) as ex:
        ex.start()
        res = trn_mc.run_mc_study(trajectories, types, regions, schedules, runs=runs, seed=seed,
                                  out_dir=out, executor=ex, requirement_m=req, rtol=rtol,
                                  max_trials=max_trials, force=args.force,
                                  progress=progress_of(args) is not False)
    trn_mc.write_outputs(res, out, plots=not args.no_plots, figure_format=args.figure_format)
    if args.json:
        print_json({"cells": res["cells"]})
    else:
        print(trn_mc.markdown(res))
        print(f"{len(res['cells'])} cells in {res['wall_s']:.1f} s; written to {out}/")
    failed = sum(c.get("runs_failed", 0) for c in res["cells"])
    total = sum(c.get("runs", 0) for c in res["cells"])
    return runs_failed_code("study trn-requirements", failed, total, max_failed) or 0


def _bar_plot(frame, path, title, label_cols, value_cols, ylabel):
    import numpy as np
    from matplotlib.figure import Figure

    from lunarnav.io import save_figure

    fig = Figure(figsize=(9, 4.5))
    ax = fig.add_subplot()
    labels = [" / ".join(str(r[c]) for c in label_cols) for _, r in frame.iterrows()]
    x = np.arange(len(labels))
    w = 0.8 / len(value_cols)
    for k, col in enumerate(value_cols):
        ax.bar(x + (k - (len(value_cols) - 1) / 2) * w, frame[col], w, label=col)
    ax.set_yscale("log")
    ax.set_xticks(x)
    ax.set_xticklabels(labels, rotation=30, ha="right", fontsize=8)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.legend(fontsize=8)
    ax.grid(True, axis="y", which="both", alpha=0.3)
    fig.tight_layout()
    save_figure(fig, path)


def run_error_sources(args):
    from lincov import studies
    from lunarnav.io import atomic_write_text, markdown_table, write_csv

    sc = load_from_args(args)
    frame = studies.error_sources_study(sc)
    out = out_dir(args, os.path.join("out", f"study-error-sources-{sc.name}"))
    write_csv(frame, os.path.join(out, "error_sources.csv"))
    md = (f"# Navigation position error by source: {sc.name}\n\n3-sigma (m); altimeter and "
          "velocimeter off; each row one source alone.\n\n" + markdown_table(frame))
    atomic_write_text(os.path.join(out, "error_sources.md"), md)
    _bar_plot(frame, os.path.join(out, figure_file(args, "error_sources")),
              f"{sc.name}: error sources",
              ["source"], ["pdi_m", "braking_end_m", "landing_m"], "3-sigma position error (m)")
    if args.json:
        print_json({"scenario": sc.name, "rows": frame.to_dict(orient="records")})
    else:
        print(md, end="")
        print(f"written to {out}/")
    return 0


def run_sensor_config(args):
    import time

    from lincov import studies
    from lunarnav.io import atomic_write_text, markdown_table, write_csv

    sc = load_from_args(args)
    workers = workers_of(args)
    t0 = time.perf_counter()
    frame = studies.sensor_config_study(sc, workers=workers)
    wall = time.perf_counter() - t0
    out = out_dir(args, os.path.join("out", f"study-sensor-config-{sc.name}"))
    write_csv(frame, os.path.join(out, "sensor_config.csv"))
    parts = [f"# Navigation position error by sensor configuration: {sc.name}\n",
             "3-sigma (km); columns cumulative: inertial, + altimeter, + velocimeter, "
             "+ gravity-error compensation.\n"]
    for cp in studies.CHECKPOINTS:
        tab = studies.sensor_config_table(frame, cp).reset_index()
        parts.append(f"## {cp}\n\n" + markdown_table(tab))
    md = "\n".join(parts)
    atomic_write_text(os.path.join(out, "sensor_config.md"), md)
    land = studies.sensor_config_table(frame, "landing").reset_index()
    _bar_plot(land, os.path.join(out, figure_file(args, "sensor_config_landing")),
              f"{sc.name}: landing navigation error by configuration",
              ["initial", "max_altitude_km"], list(studies.SENSOR_CONFIGS),
              "3-sigma position error at landing (km)")
    if args.json:
        print_json({"scenario": sc.name, "wall_s": wall, "rows": frame.to_dict(orient="records")})
    else:
        print(md, end="")
        print(f"written to {out}/ in {wall:.1f} s")
    return 0
