"""``lunarnav study``: the paper's analyses.

* ``error-sources``: navigation position error by error source ("Table 5" design);
* ``sensor-config``: navigation position error by sensor configuration ("Table 6" design);
* ``trn-requirements``: required TRN instrument accuracy (Section VI), when available.
"""

import json
import os

from lunarnav.commands._common import add_scenario_args, load_from_args, out_dir


def add_parser(subparsers):
    p = subparsers.add_parser("study", help="the paper's studies (error sources, sensors, TRN)",
                              description="Run one of the paper's analysis designs.")
    sub = p.add_subparsers(dest="study", metavar="STUDY")
    sub.required = True
    es = sub.add_parser("error-sources", help="navigation error by error source (Table 5 design)",
                        description="Navigation position error 3-sigma at PDI, end of braking and "
                                    "landing, one row per error source, altimeter and velocimeter "
                                    "off.")
    add_scenario_args(es, "out/study-error-sources-<scenario>")
    es.set_defaults(func=run_error_sources)
    cfg = sub.add_parser("sensor-config", help="navigation error by sensor configuration "
                                               "(Table 6 design)",
                         description="Navigation position error (km, 3-sigma) for cumulative "
                                     "sensor configurations, altimeter/velocimeter maximum "
                                     "altitudes 120, 20, 2 km and HIGH/LOW initial errors.")
    add_scenario_args(cfg, "out/study-sensor-config-<scenario>")
    cfg.set_defaults(func=run_sensor_config)
    try:
        from lincov import trn_study
    except ImportError:  # pragma: no cover - optional module
        trn_study = None
    if trn_study is not None and hasattr(trn_study, "add_parser"):
        trn_study.add_parser(sub)
    p.set_defaults(func=lambda args: p.print_help() or 2)
    return p


def _bar_plot(frame, path, title, label_cols, value_cols, ylabel):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from lunarnav.io import save_figure

    fig, ax = plt.subplots(figsize=(9, 4.5))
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
    _bar_plot(frame, os.path.join(out, "error_sources.png"), f"{sc.name}: error sources",
              ["source"], ["pdi_m", "braking_end_m", "landing_m"], "3-sigma position error (m)")
    if args.json:
        print(json.dumps({"scenario": sc.name, "rows": frame.to_dict(orient="records")}, indent=2))
    else:
        print(md, end="")
        print(f"written to {out}/")
    return 0


def run_sensor_config(args):
    import time

    from lincov import studies
    from lunarnav.io import atomic_write_text, markdown_table, write_csv

    sc = load_from_args(args)
    t0 = time.perf_counter()
    frame = studies.sensor_config_study(sc)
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
    _bar_plot(land, os.path.join(out, "sensor_config_landing.png"),
              f"{sc.name}: landing navigation error by configuration",
              ["initial", "max_altitude_km"], list(studies.SENSOR_CONFIGS),
              "3-sigma position error at landing (km)")
    if args.json:
        print(json.dumps({"scenario": sc.name, "wall_s": wall,
                          "rows": frame.to_dict(orient="records")}, indent=2))
    else:
        print(md, end="")
        print(f"written to {out}/ in {wall:.1f} s")
    return 0
