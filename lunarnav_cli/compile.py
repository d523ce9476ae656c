"""``lunarnav compile``: compile the numba kernels of this code version ahead of use.

Compiles what ``lunarnav mc``, ``lunarnav lincov`` and ``lunarnav validate`` need (the
nominal's kernels, then the Monte Carlo run kernel and LinCov's kernels in parallel, one
process each: :func:`validation.kernels.compile_kernels`) into numba's cache, so that the
first command after an install or an edit starts warm; a cluster image or a Dask worker
can run it at start-up. Kernels already cached for the current sources are not compiled
again (the command then takes about a second). ``--json`` prints what was compiled and
how long it took.
"""

# Imports inside functions: the command line loads only what the command it runs needs,
# so that `lunarnav --help` and a bad option answer at once.

from lunarnav_cli._common import add_command, add_set_arg, load_from_args, print_json


def add_parser(subparsers):
    p = add_command(
        subparsers, "compile", "compile the numba kernels ahead of the first run",
        "Compile (into numba's cache) the kernels of the Monte Carlo and LinCov runs of a "
        "scenario, independent ones in parallel. The kernels' types do not depend on the "
        "scenario's values: one scenario serves all.",
        ["lunarnav compile", "lunarnav compile --groups mc --json"])
    p.add_argument("--scenario", default="high",
                   help="scenario whose runs are compiled (default high; any serves)")
    add_set_arg(p)
    p.add_argument("--groups", default="mc,lincov",
                   help="comma-separated kernel groups: mc, lincov (default both)")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.set_defaults(func=run)
    return p


def run(args):
    from lunarnav.errors import InputError
    from validation.kernels import GROUPS, compile_kernels

    groups = tuple(g.strip() for g in args.groups.split(",") if g.strip())
    bad = [g for g in groups if g not in GROUPS]
    if bad or not groups:
        raise InputError(f"--groups: unknown group(s) {', '.join(bad) or '(none)'}; known: "
                         f"{', '.join(GROUPS)}")
    out = compile_kernels(load_from_args(args), groups)
    out["compile_s"] = round(out["compile_s"], 3)
    if args.json:
        print_json(out)
    elif out["groups"]:
        print(f"compiled {', '.join(out['groups'])} in {out['compile_s']:.1f} s")
    else:
        print("every kernel was already compiled for this code version")
    return 0
