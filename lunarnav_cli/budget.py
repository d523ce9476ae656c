"""``lunarnav budget``: navigation position error budget by error group (Figs. 3-6 design).

Contributions of gravity, non-gravitational disturbances, initial state and instruments
(plus map / TRN when those are on) to the 3-sigma navigation position error, against time
and altitude, with the gains of the full run: the RSS of the contributions equals the total.
Writes ``budget.csv``, ``budget_sources.csv``, ``budget.md``, ``budget_time.png``,
``budget_altitude.png`` (``--figure-format``) and ``covariance.nc`` (covariance histories with the
navigation-error contribution of every source, :mod:`lincov.export`).
"""

# Imports inside functions: the command line loads only what the command it runs needs,
# so that `lunarnav --help` and a bad option answer at once.

import os

from lunarnav_cli._common import (add_command, add_figure_format_arg, add_scenario_args,
                                  figure_file, load_from_args, out_dir, print_json)


def add_parser(subparsers):
    p = add_command(
        subparsers, "budget", "error budget of the navigation error by source group",
        "Error budget of the navigation position error: contribution of each error group "
        "against time, from one LinCov pass with the gains of the full run.",
        ["lunarnav budget --scenario high",
         "lunarnav budget --scenario low --initial low --gravity-compensation --groups trn"])
    add_scenario_args(p, "out/budget-<scenario>")
    p.add_argument("--initial", choices=("low", "intermediate", "high"), default=None,
                   help="initial-error set (default: the scenario's)")
    p.add_argument("--gravity-compensation", action="store_true",
                   help="gravity error compensation (2 mGal instead of 20 mGal)")
    p.add_argument("--groups", choices=("inertial", "trn"), default="inertial",
                   help="grouping of the sources (default: inertial)")
    add_figure_format_arg(p)
    p.set_defaults(func=run)
    return p


def run(args):
    import numpy as np

    from lincov import studies
    from lincov.engine import GROUPS
    from lincov.export import write_covariance
    from lincov.plots import plot_budget
    from lunarnav.io import atomic_write_text, markdown_table, save_figure, write_csv

    sc = studies.budget_scenario(load_from_args(args), args.initial, args.gravity_compensation)
    res = studies.run(sc, budget=True)
    groups = GROUPS[args.groups]
    frame = studies.budget_frame(res, groups)
    tag = sc.name + (f"-{args.initial}" if args.initial else "") + \
        ("-gravcomp" if args.gravity_compensation else "")
    out = out_dir(args, os.path.join("out", f"budget-{tag}"))
    write_csv(frame, os.path.join(out, "budget.csv"))
    by_source = studies.budget_frame(res, {s: (s,) for s in res.budget})
    write_csv(by_source, os.path.join(out, "budget_sources.csv"))
    write_covariance(res, os.path.join(out, "covariance.nc"))
    idx = {k: res.index_at(res.nominal.events[e]) for k, e in studies.CHECKPOINTS.items()}
    rows = []
    for g in list(groups) + ["rss", "total"]:
        rows.append({"group": g, **{f"{k}_m": float(frame[g].iloc[i]) for k, i in idx.items()}})
    import pandas as pd

    table = pd.DataFrame(rows)
    rel = float(np.max(np.abs(frame["rss"] - frame["total"]) / np.maximum(frame["total"], 1e-300)))
    md = (f"# Navigation position error budget: {tag}\n\n3-sigma (m) by group; the RSS of the "
          f"groups equals the total (largest relative difference {rel:.1e}).\n\n"
          + markdown_table(table))
    atomic_write_text(os.path.join(out, "budget.md"), md)
    title = f"{tag}: 3-sigma navigation position error by source"
    save_figure(plot_budget(frame, groups, title, "time", res.nominal),
                os.path.join(out, figure_file(args, "budget_time")))
    powered = frame[frame["t"] >= res.nominal.events["pdi"] - 120.0]
    save_figure(plot_budget(powered, groups, title, "altitude"),
                os.path.join(out, figure_file(args, "budget_altitude")))
    summary = {"scenario": sc.name, "initial": sc.initial_error.set,
               "gravity_compensation": sc.environment.gravity.compensation,
               "runtime_s": res.runtime_s, "rss_vs_total_max_rel": rel,
               "groups": {r["group"]: {k: r[f"{k}_m"] for k in studies.CHECKPOINTS} for r in rows}}
    if args.json:
        print_json(summary)
    else:
        print(md, end="")
        print(f"written to {out}/")
    return 0
