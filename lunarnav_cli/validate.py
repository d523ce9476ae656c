"""``lunarnav validate``: does the Monte Carlo agree with LinCov, and how sure are we.

``lunarnav validate --scenario high --runs 1000 --seed 1 --out DIR`` runs (or reuses, when
``DIR/mc`` holds a matching campaign, resuming an unfinished one) the Monte Carlo campaign
and the LinCov on the same scenario, compares sigma by sigma (95 % intervals, the 10 %
equivalence test, mean check, kurtosis, NEES; one decision per campaign at a calibrated
family-wise level) and writes ``report.md``, a self-contained ``report.html``,
``comparisons.csv``, ``dispersions.parquet`` (each run's deorbit draws beside its landing
errors, for the report's "What drives the landing error") and the plots (PNG, or
``--figure-format svg|pdf``); with ``--outputs all,residuals`` also the filter residual
check per sensor (innovations against LinCov, NIS against the onboard S).
``--sources NAME`` validates one error source alone, ``--set`` changes scenario values;
``--outputs`` / ``--output-step`` choose what the campaign stores (the compared groups
nav_error, rel_error and dispersion are required; a coarser step compares fewer times).
``--requirement R`` checks a landing requirement at 99.73 %; ``--plan`` flies nothing and
prints the campaign sizes that detect given mismatches.
``--json`` prints the verdict summary (one line). Exit code 0 for agree (and
inconclusive, with a warning), 1 for disagree (0 with ``--no-fail``), 3 when more runs
failed than ``--max-failed`` allows, 70 with a clear message (no traceback; the campaign
kept) when the comparison fails after the campaign was flown.
"""

# Imports inside functions: the command line loads only what the command it runs needs,
# so that `lunarnav --help` and a bad option answer at once.

import sys

from lunarnav_cli._common import (EXIT_FAULT, EXIT_WORKERS_LOST, add_command,
                                       add_figure_format_arg, add_max_failed_arg,
                                       add_no_fail_arg, add_scenario_arg, add_set_arg,
                                       print_json, runs_failed_code, verdict_code)
from lunarnav_cli._log import add_progress_args, progress_of
from lunarnav.errors import InputError


def add_parser(subparsers):
    from lunarnav_cli.mc import add_outputs_args

    p = add_command(
        subparsers, "validate", "compare Monte Carlo statistics with LinCov",
        "Run the Monte Carlo campaign and LinCov on one scenario and test, with statistical "
        "confidence, whether they agree within 10 %.",
        ["lunarnav validate --scenario high --runs 1000 --seed 1 --out out/validate-high",
         "lunarnav validate --plan --mismatch 0.15,0.2",
         "lunarnav validate --scenario high --runs 1000 --requirement 100 --out out/v",
         "lunarnav validate --scenario high --runs 300 --t-end 600 --sources gravity "
         "--out out/validate-gravity"])
    add_scenario_arg(p, default="high")
    add_set_arg(p)
    p.add_argument("--runs", default=None, help="number of Monte Carlo runs (>= 10)")
    p.add_argument("--seed", default="0", help="root seed (integer >= 0), default 0")
    p.add_argument("--out", default=None, help="report directory (the campaign goes in OUT/mc)")
    p.add_argument("--requirement", default=None, metavar="METRES",
                   help="landing requirement on the 3-D site-relative navigation position "
                        "error (m): checked at 99.73 %% with 90 %% confidence (binomial)")
    p.add_argument("--plan", action="store_true",
                   help="fly nothing: print the runs that detect each --mismatch with "
                        "--power, and the runs that show agreement")
    p.add_argument("--mismatch", default="0.15,0.2,0.3,0.5",
                   help="with --plan: relative sigma mismatches (comma-separated, e.g. "
                        "0.15 for a ratio of 1.15 or 0.85); default 0.15,0.2,0.3,0.5")
    p.add_argument("--power", default="0.8",
                   help="with --plan: detection probability, default 0.8")
    p.add_argument("--workers", default=None, help="worker processes (default: all cores)")
    p.add_argument("--sources", default=None,
                   help="comma-separated error sources to keep on (others off)")
    p.add_argument("--t-end", dest="t_end", default=None,
                   help="compare up to this time (s from deorbit start); default landing")
    add_outputs_args(p)
    p.add_argument("--force", action="store_true",
                   help="replace OUT/mc if it holds a campaign of another scenario/seed")
    add_progress_args(p)
    add_max_failed_arg(p)
    add_no_fail_arg(p)
    p.add_argument("--json", action="store_true", help="print the verdict summary as JSON")
    add_figure_format_arg(p)
    from validation.dask_executor import add_cli_options

    add_cli_options(p)
    p.set_defaults(func=run, only=None)
    return p


#: the smallest campaign the verdict's calibration covers
MIN_RUNS = 10


def _positive_float(text, name):
    try:
        v = float(text)
    except (TypeError, ValueError):
        raise InputError(f"{name}: expected a number, got {text!r}") from None
    if not (v > 0 and v < float("inf")):
        raise InputError(f"{name} must be positive and finite, got {text!r}")
    return v


def _plan(args):
    from validation.compare import plan

    power = _positive_float(args.power, "--power")
    if not 0.5 <= power < 1:
        raise InputError(f"--power must lie in [0.5, 1), got {args.power}")
    mism = [_positive_float(x, "--mismatch") for x in str(args.mismatch).split(",") if x.strip()]
    if not mism:
        raise InputError("--mismatch: give at least one relative mismatch, e.g. 0.15")
    if any(m >= 1 for m in mism):
        raise InputError(f"--mismatch values are relative (0.15 for 15 %), got {args.mismatch}")
    table = plan(mism, power)
    if args.json:
        print_json(table)
        return 0
    print(f"runs for a decision (family-wise alpha {table['alpha']:g}, tolerance "
          f"+-{100 * table['tol']:.0f} %, {table['checkpoint_items']} headline checkpoint "
          f"items, power {100 * power:g} %):")
    print(f"- 'agree' when the engines agree exactly: {table['runs_for_agree']} runs "
          f"(at least {table['min_runs']} to show agreement at all)")
    for r in table["mismatches"]:
        hi = r["runs_ratio_above"] if r["runs_ratio_above"] is not None else "never"
        lo = r["runs_ratio_below"] if r["runs_ratio_below"] is not None else "never"
        print(f"- 'disagree' for a {100 * r['mismatch']:g} % mismatch on one item: ratio "
              f"{1 + r['mismatch']:.3g}: {hi} runs; ratio {1 - r['mismatch']:.3g}: {lo} runs")
    print("- a mismatch within the tolerance never gives 'disagree' (by design), and one at "
          f"the tolerance gives 'agree' with at most {100 * table['alpha']:g} % probability "
          "at any N")
    return 0


def run(args):
    from lunarnav_cli.mc import effective_scenario, parse_options

    if args.plan:
        return _plan(args)
    for name in ("runs", "out"):
        if getattr(args, name) is None:
            raise InputError(f"--{name} is required (or --plan, which flies nothing)")
    opts = parse_options(args)
    if opts["runs"] < MIN_RUNS:
        raise InputError(f"--runs must be >= {MIN_RUNS} for a comparison (the verdict's "
                         f"calibration starts there), got {opts['runs']}")
    requirement = (None if args.requirement is None
                   else _positive_float(args.requirement, "--requirement"))
    from validation.harness import check_kept_outputs

    check_kept_outputs(opts["outputs"])
    from validation.executors import limit_threads

    limit_threads()
    from validation.dask_executor import WorkersLostError, executor_from_options
    from validation.harness import ComparisonFailed, validate
    from validation.kernels import compile_kernels

    scenario = effective_scenario(args, opts)
    try:
        with executor_from_options(args, opts["workers"]) as ex:
            # a cold cache: the run kernel and LinCov's compiled at once, before the runs
            compile_s = compile_kernels(scenario, ("mc", "lincov"))["compile_s"]
            comp, summary, paths = validate(scenario, args.out, opts["runs"], opts["seed"],
                                            executor=ex, t_end=opts["t_end"], force=args.force,
                                            progress=progress_of(args),
                                            requirement_m=requirement,
                                            release_executor=True, outputs=opts["outputs"],
                                            output_step=opts["output_step"],
                                            figure_format=args.figure_format)
    except WorkersLostError as exc:
        print(f"lunarnav validate: error: {exc}; run the same command again to resume",
              file=sys.stderr)
        return EXIT_WORKERS_LOST
    except ComparisonFailed as exc:
        print(f"lunarnav validate: error: {exc}", file=sys.stderr)
        return EXIT_FAULT
    summary["compile_s"] = round(compile_s, 3)
    if args.json:
        print_json(summary)
    else:
        print(f"verdict: {summary['verdict']} ({summary['runs']} runs; "
              f"{summary['failures']} headline item(s) shown outside "
              f"+-{100 * summary['tolerance']:.0f} %, family-wise alpha {summary['alpha']:g})")
        print(f"power: {comp.power_line()}")
        if summary["verdict"] == "inconclusive":
            print(f"to decide: {comp.decide_text()}")
        if summary.get("requirement"):
            print(f"requirement: {summary['requirement']['statement']}")
        print(f"report: {paths.get('report.md', args.out)}")
    return (runs_failed_code("validate", summary["runs_failed"],
                             summary["runs"] + summary["runs_failed"], opts["max_failed"])
            or verdict_code("validate", summary["verdict"], args.no_fail))
