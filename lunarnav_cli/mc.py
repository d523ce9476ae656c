"""``lunarnav mc``: run (or resume) a seeded Monte Carlo campaign.

``lunarnav mc --scenario high --runs 1000 --seed 7 --out DIR`` flies the runs on all
cores (one BLAS/numba thread per worker), shows a progress bar on stderr and writes
``DIR/results/`` (a Parquet file per run, one row per output time), ``DIR/manifest.json`` and
``DIR/summary.json`` (see :mod:`validation.campaign`). The same command after an
interruption completes the campaign without redoing finished runs. ``--only K[,K...]``
rebuilds single runs (bit-identical to the same runs of the full campaign);
``--sources gravity,initial_state`` keeps only those error sources on; ``--set`` changes
scenario values. ``--outputs nav_error,dispersion`` stores only those output groups and
``--output-step 10`` a row every 10 s (and the last); the summary uses every row;
``--outputs all,residuals`` also records each update's filter residuals
(``DIR/residuals/``). ``--json`` prints the campaign summary (counts, rejected stored runs and
the ensemble statistics at PDI, end of braking and landing) on one line; otherwise the
ensemble 3-sigma is printed as tables (also in summary.json). More failed runs than
``--max-failed`` allows give exit code 3. ``--dask-local N`` or
``--scheduler tcp://HOST:8786`` run the campaign on Dask (docs/distributed.md).
"""

# Imports inside functions: the command line loads only what the command it runs needs,
# so that `lunarnav --help` and a bad option answer at once.

import logging
import os
import sys

from lunarnav_cli._common import (EXIT_WORKERS_LOST, add_command,
                                       add_max_failed_arg, add_scenario_arg, add_set_arg,
                                       load_from_args, max_failed_of, nonneg_int, parse_sets,
                                       print_json, runs_failed_code)
from lunarnav.cores import default_workers
from lunarnav.errors import InputError
from lunarnav_cli._log import add_progress_args, progress_of


def _refused(out_dir, force):
    """Whether ``out_dir`` is a non-empty directory without a manifest (the campaign will
    refuse it unless ``--force``): then no worker is started for nothing."""
    return (not force and os.path.isdir(out_dir) and bool(os.listdir(out_dir))
            and not os.path.exists(os.path.join(out_dir, "manifest.json")))


def add_parser(subparsers):
    p = add_command(
        subparsers, "mc", "run a seeded, resumable Monte Carlo campaign",
        "Fly Monte Carlo runs of a scenario (truth, sensors, onboard EKF, control) and write "
        "tidy Parquet results; rerun the same command to resume.",
        ["lunarnav mc --scenario high --runs 1000 --seed 7 --out out/mc-high",
         "lunarnav mc --scenario high --only 42 --seed 7 --out out/mc-high-42",
         "lunarnav mc --scenario high --runs 20 --t-end 600 --set sources.gravity.scale=2 "
         "--json --out out/mc-g2"])
    add_scenario_arg(p)
    add_set_arg(p)
    p.add_argument("--runs", default=None, help="number of runs (indices 0 .. runs-1)")
    p.add_argument("--only", default=None,
                   help="comma-separated run indices to (re)build alone, e.g. 7 or 3,8")
    p.add_argument("--seed", default="0", help="root seed (integer >= 0), default 0")
    p.add_argument("--out", required=True, help="campaign directory")
    p.add_argument("--workers", default=None, help="worker processes (default: the cores this process may run on, its CPU affinity)")
    p.add_argument("--sources", default=None,
                   help="comma-separated error sources to keep on (others off), e.g. "
                        "gravity,initial_state; default: the scenario's switches")
    p.add_argument("--t-end", dest="t_end", default=None,
                   help="stop every run at this time (s from deorbit start); default landing")
    add_outputs_args(p)
    p.add_argument("--force", action="store_true",
                   help="replace a directory holding a campaign of another scenario/seed")
    add_progress_args(p)
    add_max_failed_arg(p)
    p.add_argument("--json", action="store_true",
                   help="print the summary (counts, ensemble statistics) as one line of JSON")
    from validation.dask_executor import add_cli_options

    add_cli_options(p)
    p.set_defaults(func=run)
    return p


#: The names of :data:`truth_sim.simulator.OUTPUT_GROUPS`, for the help text (building the
#: parser imports no numba; tests/test_cli.py checks the two agree).
OUTPUT_GROUP_NAMES = ("truth", "estimate", "nav_error", "rel_error", "dispersion",
                      "filter_sigma", "filter_cov")


def add_outputs_args(p):
    """``--outputs GROUPS`` and ``--output-step S`` (what the run files keep)."""
    p.add_argument("--outputs", default=None, metavar="GROUPS",
                   help="comma-separated output groups to store (t always): "
                        f"{', '.join(OUTPUT_GROUP_NAMES)}; default all. Add residuals "
                        "(e.g. all,residuals) to record each update's innovation, onboard "
                        "S and NIS (off by default)")
    p.add_argument("--output-step", dest="output_step", default=None, metavar="S",
                   help="store a row every S seconds (a multiple of the scenario's "
                        "simulation.output_interval_s) and the last; default every output time")


def parse_options(args):
    """Validate the options; returns a dict (raises InputError naming the option)."""
    if (args.runs is None) == (args.only is None):
        raise InputError("give exactly one of --runs N or --only K[,K...]")
    opts = {"runs": None, "only": None}
    if args.runs is not None:
        opts["runs"] = nonneg_int(args.runs, "--runs")
    else:
        parts = [x.strip() for x in str(args.only).split(",") if x.strip()]
        if not parts:
            raise InputError("--only: give at least one run index")
        opts["only"] = [nonneg_int(x, "--only") for x in parts]
    from validation.campaign import RUN_OVERHEAD_BYTES, check_disk

    # the disk the runs need at least, before the simulator loads or a worker starts
    check_disk(args.out, opts["runs"] if opts["only"] is None else len(opts["only"]),
               RUN_OVERHEAD_BYTES)
    opts["seed"] = nonneg_int(args.seed, "--seed")
    if args.workers is None:
        opts["workers"] = default_workers()
    else:
        opts["workers"] = nonneg_int(args.workers, "--workers")
        if opts["workers"] < 1:
            raise InputError("--workers must be >= 1")
    opts["t_end"] = None
    if args.t_end is not None:
        try:
            t = float(args.t_end)
        except ValueError:
            raise InputError(f"--t-end: expected seconds, got {args.t_end!r}") from None
        if not t > 0.0:
            raise InputError(f"--t-end must be > 0 s, got {args.t_end}")
        opts["t_end"] = t
    opts["sources"] = None
    if args.sources is not None:
        from lunarnav.scenario import SOURCE_NAMES

        names = [x.strip() for x in args.sources.split(",") if x.strip()]
        bad = [x for x in names if x not in SOURCE_NAMES]
        if bad:
            raise InputError(f"--sources: unknown source(s) {', '.join(bad)}; known: "
                             f"{', '.join(SOURCE_NAMES)}")
        opts["sources"] = tuple(names)
    from validation.campaign import check_outputs

    opts["outputs"], opts["output_step"] = check_outputs(args.outputs, args.output_step)
    parse_sets(args.set)  # syntax checked before any work starts
    opts["max_failed"] = max_failed_of(args)
    return opts


def effective_scenario(args, opts):
    """The scenario of ``--scenario`` with ``--nominal``, ``--set`` and ``--sources`` applied."""
    scenario = load_from_args(args)
    if opts["sources"] is not None:
        scenario = scenario.with_sources(only=opts["sources"])
    return scenario


def run(args):
    opts = parse_options(args)
    logging.getLogger(__name__).debug(
        "mc: %s into %s, seed %d, %d worker(s)%s", f"{opts['runs']} runs" if opts["only"] is None
        else f"runs {opts['only']}", args.out, opts["seed"], opts["workers"],
        " (the CPU affinity)" if args.workers is None else "")
    from validation.executors import limit_threads

    limit_threads()
    from lunarnav.scenario import available_scenarios
    from validation.campaign import run_campaign
    from validation.dask_executor import WorkersLostError, executor_from_options
    from validation.kernels import compile_kernels

    name = args.scenario
    if not os.path.exists(name) and name not in available_scenarios():
        raise InputError(f"--scenario: {name!r} is neither a shipped scenario "
                         f"({', '.join(available_scenarios())}) nor an existing file")
    try:
        with executor_from_options(args, opts["workers"]) as ex:
            if not _refused(args.out, args.force):
                ex.start()  # the fork server imports the simulator while we load and build
            scenario = effective_scenario(args, opts)
            compile_s = 0.0
            if not _refused(args.out, args.force):  # the run kernel once, not in each worker
                compile_s = compile_kernels(scenario, ("mc",))["compile_s"]
            summary = run_campaign(scenario, args.out, opts["seed"], runs=opts["runs"],
                                   only=opts["only"], executor=ex, t_end=opts["t_end"],
                                   force=args.force, progress=progress_of(args),
                                   outputs=opts["outputs"], output_step=opts["output_step"])
    except WorkersLostError as exc:
        print(f"lunarnav mc: error: {exc}; run the same command again to resume", file=sys.stderr)
        return EXIT_WORKERS_LOST
    summary["compile_s"] = round(compile_s, 3)
    if args.json:
        print_json(summary)
    else:
        from validation.campaign import format_ensemble, saturation_line

        print(f"{summary['runs_completed']} runs completed, {summary['runs_failed']} failed "
              f"({summary['runs_reused']} found done, {len(summary['runs_rejected'])} "
              f"rejected and run again) in {summary['wall_s']:.1f} s (compiling before: "
              f"{summary['compile_s']:.1f} s); "
              f"results: {summary['results']}")
        print(saturation_line(summary["saturated_runs"], scenario.vehicle.throttle_saturation,
                              summary["runs_completed"]))
        td = summary["touchdown"]
        if td is not None:
            q = td["quantities"]
            print(f"touchdown ({td['runs']} runs, {td['extrapolated']} extrapolated past the "
                  f"nominal's end, {td['without']} without): descent rate "
                  f"{q['descent_rate']['mean']:.3g} m/s mean, 99.73 % "
                  f"{q['descent_rate']['q9973']:.3g} m/s; horizontal speed 99.73 % "
                  f"{q['horizontal_speed']['q9973']:.3g} m/s; tilt 99.73 % "
                  f"{q['tilt']['q9973']:.3g} rad")
        if summary["ensemble"]:
            print(format_ensemble(summary["ensemble"]))
    n = summary["runs_completed"] + summary["runs_failed"]
    return runs_failed_code("mc", summary["runs_failed"], n, opts["max_failed"]) or 0
