"""``lunarnav verify``: each model's analytic partials against central differences.

``lunarnav verify --scenario high`` evaluates each sensor's truth rows (84 states) and
navigation rows (81 states), and the onboard navigation dynamics' ``F_hat``, at points along
the nominal and at dispersed states, recomputes them by central differences of the model
function itself, and prints, per model and layout, the worst relative error and where it is
(:mod:`validation.verify`). Exit code 1 when a block exceeds ``--tolerance``, naming the
model, the row, the state and the point; ``--json`` prints the table on one line.

``--linear-limit`` adds the closed-loop check (:mod:`validation.linear_limit`): a Monte Carlo
campaign of ``--runs`` runs with every error source at 1/100 against LinCov, state by state
at the checkpoints and sensor by sensor in the filter residuals, strictly (the sampling
noise alone, no 10 % tolerance); exit 1 names the item that differs.
"""

# Imports inside functions: the command line loads only what the command it runs needs,
# so that `lunarnav --help` and a bad option answer at once.

import sys

from lunarnav.errors import InputError
from lunarnav_cli._common import (add_command, add_scenario_arg, add_set_arg, add_workers_arg,
                                  load_from_args, nonneg_int, out_dir, print_json, workers_of)
from lunarnav_cli._log import add_progress_args, progress_of

SENSOR_NAMES = ("star_camera", "altimeter", "velocimeter", "trn_position", "trn_angles")
MODEL_NAMES = SENSOR_NAMES + ("navigation_dynamics",)
#: Fewest runs of the linear-limit campaign (its bands are strict: fewer runs see little).
LINEAR_LIMIT_MIN_RUNS = 50


def add_parser(subparsers):
    p = add_command(
        subparsers, "verify", "check every model's partials against central differences",
        "Evaluate each sensor's analytic truth and navigation rows, and the navigation "
        "dynamics' F_hat, at points along the nominal and at dispersed states and compare "
        "them with central differences of the model function, block by block of the state "
        "layout.",
        ["lunarnav verify --scenario high",
         "lunarnav verify --scenario low --models altimeter,velocimeter --json",
         "lunarnav verify --scenario high --linear-limit --out out/verify-high"])
    add_scenario_arg(p, "high")
    add_set_arg(p)
    p.add_argument("--models", default=None, metavar="NAMES",
                   help=f"comma-separated models to check (default all: {', '.join(MODEL_NAMES)})")
    p.add_argument("--points", type=int, default=4, metavar="N",
                   help="points along the nominal per sensor, and as many dispersed (default 4)")
    p.add_argument("--seed", type=int, default=0, help="seed of the dispersed points (default 0)")
    p.add_argument("--tolerance", type=float, default=None, metavar="REL",
                   help="largest relative error of a block that passes (default 1e-5)")
    p.add_argument("--json", action="store_true", help="print the table as one JSON line")
    p.add_argument("--linear-limit", dest="linear_limit", action="store_true",
                   help="also fly a Monte Carlo campaign with every error source at 1/100 and "
                        "check it against LinCov state by state and sensor by sensor, within "
                        "the sampling noise (docs/validation.md, \"Linear limit\")")
    p.add_argument("--runs", default="300", metavar="N",
                   help="runs of the --linear-limit campaign (>= 50, default 300: a 20 %% error "
                        "of a predicted sigma is then seen in nearly every campaign)")
    p.add_argument("--out", default=None, metavar="DIR",
                   help="folder of the --linear-limit campaign and its report (default "
                        "out/verify-<scenario>); an interrupted campaign resumes there")
    add_workers_arg(p, "--linear-limit runs")
    add_progress_args(p)
    p.set_defaults(func=run)
    return p


def _options(args):
    models = list(MODEL_NAMES)
    if args.models is not None:
        models = [s.strip() for s in args.models.split(",") if s.strip()]
        bad = [s for s in models if s not in MODEL_NAMES]
        if bad or not models:
            raise InputError(f"--models: unknown model(s) {', '.join(bad) or '(none given)'}; "
                             f"known: {', '.join(MODEL_NAMES)}")
    if args.points < 1:
        raise InputError(f"--points must be >= 1, got {args.points}")
    tol = args.tolerance
    if tol is not None and not tol > 0:
        raise InputError(f"--tolerance must be > 0, got {tol}")
    runs = nonneg_int(args.runs, "--runs")
    if runs < LINEAR_LIMIT_MIN_RUNS:
        raise InputError(f"--runs must be >= {LINEAR_LIMIT_MIN_RUNS} for the linear-limit "
                         f"check, got {runs}")
    return models, tol, runs


def run(args):
    from validation.verify import TOLERANCE, verify

    models, tol, runs = _options(args)
    sc = load_from_args(args)
    workers = workers_of(args)
    sensors = [m for m in models if m in SENSOR_NAMES]
    res = verify(sc, sensors=sensors, n_nominal=args.points, n_dispersed=args.points,
                 seed=args.seed, tolerance=TOLERANCE if tol is None else tol,
                 dynamics="navigation_dynamics" in models)
    lin = _linear_limit(args, sc, runs, workers) if args.linear_limit else None
    ok = res.ok and (lin is None or lin.ok)
    if args.json:
        print_json({"scenario": sc.name, "tolerance": res.tolerance, "ok": ok,
                    "partials_ok": res.ok, "skipped": res.skipped,
                    "blocks": res.table.to_dict(orient="records"), "failures": res.failures(),
                    "linear_limit": None if lin is None else lin.to_json()})
        return 0 if ok else 1
    t = res.table
    for (model, layout), g in t.groupby(["model", "layout"], sort=False):
        worst = g.loc[g["worst_rel"].idxmax()]
        print(f"{model:19s} {layout:5s} rows: {int(g['points'].iloc[0])} points, "
              f"{len(g)} blocks, worst relative error {worst['worst_rel']:.2e} "
              f"({worst['block']}){'' if g['ok'].all() else '  FAILED'}")
    for s, why in res.skipped.items():
        print(f"{s:19s} skipped: {why}")
    for line in res.failures():
        print(f"lunarnav verify: {line}", file=sys.stderr)
    print(f"{'all partials agree' if res.ok else 'partials disagree'} with central "
          f"differences within {res.tolerance:g}")
    if lin is not None:
        _print_linear_limit(lin)
    return 0 if ok else 1


def _linear_limit(args, scenario, runs, workers):
    """The linear-limit check of ``scenario`` (:func:`validation.linear_limit.linear_limit`)
    on ``workers`` local processes."""
    from validation.executors import LocalProcessExecutor, limit_threads
    from validation.linear_limit import linear_limit

    limit_threads()
    out = out_dir(args, f"out/verify-{scenario.name}")
    with LocalProcessExecutor(workers, preload=("truth_sim.preload",
                                                "validation.campaign")) as ex:
        return linear_limit(scenario, out, runs=runs, seed=args.seed, executor=ex,
                            progress=progress_of(args))


def _print_linear_limit(lin):
    t = lin.table
    for (kind, stat), g in t.groupby(["kind", "statistic"], sort=False):
        far = g.loc[(g["value"] - 1.0).abs().idxmax()]
        where = f" at {far['checkpoint']}" if kind == "state" else ""
        lo, hi = g["lo"].min(), g["hi"].max()
        band = "[" + ", ".join("-" if v != v else f"{v:.3f}" for v in (lo, hi)) + "]"
        print(f"linear limit {kind:6s} {stat:11s}: {len(g):2d} items, {int((~g['ok']).sum())} "
              f"outside {band}; farthest {far['item']}{where} {far['value']:.3f}")
    for line in lin.failures():
        print(f"lunarnav verify: {line}", file=sys.stderr)
    print(f"linear limit ({lin.runs} runs, every source at {lin.scale:g}): "
          f"{'the Monte Carlo is LinCov within the sampling noise' if lin.ok else 'FAILED'}; "
          f"report: {lin.paths.get('report.md', '')}")
