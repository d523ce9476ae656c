"""``lunarnav lincov``: navigation error and dispersion covariance along the nominal.

Writes ``history.csv`` (1-sigma per LVLH axis and 3-sigma RSS over time), ``covariance.nc``
(the 12 x 12 covariance histories, :mod:`lincov.export`), ``summary.md`` (values at PDI,
end of braking and landing) and ``histories.png`` (or ``.svg``, ``.pdf``: ``--figure-format``)
to ``--out``; ``--json`` prints the summary. The reported ``runtime_s`` is the engine's run
(:func:`lincov.engine.run_lincov`) with its compiled kernels already loaded
(:func:`lincov.engine.load_kernels`); ``compile_s`` beside it is the time spent compiling
kernels before (0 when numba's cache had them all: :func:`lunarnav.kernel_cache.compile_seconds`).
"""

# Imports inside functions: the command line loads only what the command it runs needs,
# so that `lunarnav --help` and a bad option answer at once.

import os

from lunarnav_cli._common import (add_command, add_figure_format_arg, add_scenario_args,
                                  figure_file, load_from_args, out_dir, print_json)


def add_parser(subparsers):
    p = add_command(
        subparsers, "lincov", "linear covariance analysis of the closed loop",
        "Propagate the truth-dispersion / navigation-dispersion covariance (84 + 81 states) and "
        "the onboard covariance along the nominal trajectory.",
        ["lunarnav lincov --scenario high --json",
         "lunarnav lincov --scenario low --set sensors.altimeter.max_altitude_km=2 --out out/lc"])
    add_scenario_args(p, "out/lincov-<scenario>")
    add_figure_format_arg(p)
    p.set_defaults(func=run)
    return p


def summary_markdown(s):
    lines = [f"# LinCov: {s['scenario']}", "",
             f"runtime {s['runtime_s']:.2f} s (compiling before it "
             f"{s.get('compile_s', 0.0):.1f} s); scenario {s['scenario_hash'][:12]}, "
             f"code {s['code_hash'][:12]}", "",
             "| 3-sigma | PDI | end of braking | landing |", "| --- | --- | --- | --- |"]
    for key, label in (("nav_position_3sigma_m", "navigation position (m)"),
                       ("nav_velocity_3sigma_mps", "navigation velocity (m/s)"),
                       ("nav_attitude_3sigma_rad", "navigation attitude (rad)"),
                       ("relative_position_3sigma_m", "relative position (m)"),
                       ("dispersion_position_3sigma_m", "position dispersion (m)")):
        v = s[key]
        lines.append(f"| {label} | {v['pdi']:.4g} | {v['braking_end']:.4g} | {v['landing']:.4g} |")
    return "\n".join(lines) + "\n"


def run(args):
    from lincov import studies
    from lincov.export import write_covariance
    from lincov.plots import plot_histories
    from lunarnav.io import atomic_write_text, save_figure, write_csv

    from lincov.engine import load_kernels
    from lunarnav.kernel_cache import compile_seconds
    from trajectory.design import build_nominal

    sc = load_from_args(args)
    # kernels loaded first: the reported runtime is the engine's (the nominal is cached)
    load_kernels(sc, build_nominal(sc))
    res = studies.run(sc)
    out = out_dir(args, os.path.join("out", f"lincov-{sc.name}"))
    frame = studies.history_frame(res)
    write_csv(frame, os.path.join(out, "history.csv"))
    write_covariance(res, os.path.join(out, "covariance.nc"))
    s = studies.summary(res)
    s["compile_s"] = round(compile_seconds(), 3)
    atomic_write_text(os.path.join(out, "summary.md"), summary_markdown(s))
    save_figure(plot_histories(frame, res.nominal,
                               f"{sc.name}: 3-sigma navigation error and dispersion"),
                os.path.join(out, figure_file(args, "histories")))
    if args.json:
        print_json(s)
    else:
        print(summary_markdown(s), end="")
        print(f"written to {out}/ (history.csv, covariance.nc, summary.md, "
              f"{figure_file(args, 'histories')})")
    return 0
