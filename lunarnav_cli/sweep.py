"""``lunarnav sweep``: LinCov over the full grid of values of one or more scenario keys.

Usage::

    lunarnav sweep --scenario NAME|PATH --vary KEY=V1,V2,... [--vary ...] [--set KEY=VALUE ...]
                   [--out DIR] [--json] [--workers N] [--figure-format png|svg|pdf]

Each ``--vary`` names a dotted scenario key and its values in the file's own units, each
read as a ``--set`` value is (TOML; a bare word is a string; commas inside ``[...]`` or
quotes belong to the value: ``--vary 'sensors.velocimeter.noise_m_per_s=[0.1,0.1,0.1]'``
is one value). ``--set`` applies to every combination. Writes to ``--out`` (default
``out/sweep-<scenario>``):

* ``sweep.csv`` and ``sweep.parquet``: one row per combination (last ``--vary`` fastest),
  the varied keys' values, then the 3-sigma navigation position error at PDI, end of
  braking and landing (m), the velocity error at the same points (m/s) and the relative
  (lander-to-site) position error at landing (m) (:func:`lincov.studies.sweep`);
* ``sweep_<key>.png`` (``--figure-format``) for each varied key: each metric against that
  key, one line per combination of the other keys' values.

``--json`` prints the rows. Every key and value is checked before the first LinCov run.
"""

# Imports inside functions: the command line loads only what the command it runs needs,
# so that `lunarnav --help` and a bad option answer at once.

import os

from lunarnav.errors import InputError
from lunarnav_cli._common import (add_command, add_figure_format_arg, add_scenario_arg,
                                  add_set_arg, add_workers_arg, figure_file, load_from_args,
                                  out_dir, parse_sets, split_assignment, print_json, workers_of)
from lunarnav_cli.scenario import format_value


def add_parser(subparsers):
    p = add_command(
        subparsers, "sweep", "LinCov over a grid of scenario values",
        "Run LinCov for every combination of the values of the --vary keys (in the scenario "
        "file's own units) on the local cores, and write one row per combination: the values, "
        "then the 3-sigma navigation position and velocity error at PDI, end of braking and "
        "landing and the relative position error at landing (CSV, Parquet, one PNG per key).",
        ["lunarnav sweep --scenario high --vary sensors.altimeter.max_altitude_km=2,5,10,20,40",
         "lunarnav sweep --scenario low --vary sensors.altimeter.max_altitude_km=2,20 "
         "--vary initial_error.set=low,high --json"])
    add_scenario_arg(p)
    p.add_argument("--vary", action="append", default=[], metavar="KEY=V1,V2,...",
                   help="a dotted scenario key and the values to sweep, comma-separated, in the "
                        "file's units (repeatable: the full grid of combinations is run)")
    add_set_arg(p)
    p.add_argument("--out", default=None, help="output directory (default: out/sweep-<scenario>)")
    p.add_argument("--json", action="store_true", help="print the rows as JSON on stdout")
    add_workers_arg(p, "combinations")
    add_figure_format_arg(p)
    p.set_defaults(func=run)
    return p


def split_values(key, text):
    """``"2,5,[1,2]"`` -> ``["2", "5", "[1,2]"]``: commas inside brackets or quotes stay."""
    parts, depth, quote, cur = [], 0, None, []
    for ch in text:
        if quote:
            quote = None if ch == quote else quote
        elif ch in "\"'":
            quote = ch
        elif ch in "[{":
            depth += 1
        elif ch in "]}":
            depth -= 1
            if depth < 0:
                raise InputError(f"--vary {key}: unbalanced brackets in {text!r}")
        elif ch == "," and depth == 0:
            parts.append("".join(cur))
            cur = []
            continue
        cur.append(ch)
    if depth or quote:
        raise InputError(f"--vary {key}: unbalanced {'quotes' if quote else 'brackets'} in "
                         f"{text!r}")
    parts.append("".join(cur))
    return parts


def parse_varies(items):
    """``["KEY=V1,V2", ...]`` -> ``{key: [value, ...]}`` (values parsed as ``--set`` values).

    Raises InputError naming the option or the key: no ``--vary``, no ``=``, an empty key,
    no values or an empty one, a key varied twice.
    """
    if not items:
        raise InputError("--vary: give at least one KEY=V1,V2,...")
    out = {}
    for item in items:
        key, text = split_assignment(item, "--vary", "KEY=V1,V2,...")
        if key in out:
            raise InputError(f"--vary {key}: key varied twice (give all its values in one "
                             "--vary)")
        if not text.strip():
            raise InputError(f"--vary {key}: no values")
        pieces = split_values(key, text)
        if any(not p.strip() for p in pieces):
            raise InputError(f"--vary {key}: empty value in {text!r}")
        out[key] = [parse_sets([f"{key}={p}"])[key] for p in pieces]
    return out


def _is_number(v):
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def plot_key(frame, key, keys, title):
    """Each sweep metric against ``key``: one panel per metric, one line per combination of
    the other varied keys' values (log scale). Numbers go on a linear axis in their order,
    other values (strings, booleans, arrays) as categories in the order given. Returns the
    Figure."""
    from matplotlib.figure import Figure

    from lincov.studies import SWEEP_METRICS

    values = list(dict.fromkeys(format_value(v) for v in frame[key]))
    numeric = all(_is_number(v) for v in frame[key])
    others = [k for k in keys if k != key]
    fig = Figure(figsize=(10, 11))
    axes = fig.subplots(4, 2).ravel()
    groups = ([((), frame)] if not others else
              list(frame.groupby([frame[k].map(format_value) for k in others], sort=False)))
    for ax, (col, _, _) in zip(axes, SWEEP_METRICS):
        for g, sub in groups:
            g = g if isinstance(g, tuple) else (g,)
            label = ", ".join(f"{k.rsplit('.', 1)[-1]}={v}" for k, v in zip(others, g)) or None
            x = (sub[key].astype(float).to_numpy() if numeric
                 else [values.index(format_value(v)) for v in sub[key]])
            ax.plot(x, sub[col].to_numpy(), marker="o", label=label)
        ax.set_yscale("log")
        ax.set_title(col, fontsize=9)
        ax.grid(True, which="both", alpha=0.3)
        if not numeric:
            ax.set_xticks(range(len(values)))
            ax.set_xticklabels(values, fontsize=8)
    axes[-1].axis("off")
    if others:
        handles, labels = axes[0].get_legend_handles_labels()
        axes[-1].legend(handles, labels, loc="center", fontsize=8,
                        title=", ".join(k.rsplit(".", 1)[-1] for k in others))
    for ax in axes[-3:-1]:
        ax.set_xlabel(key, fontsize=8)
    fig.suptitle(title)
    # fixed margins: the 4 x 2 grid needs no layout engine (tight_layout took ~0.9 s)
    fig.subplots_adjust(left=0.08, right=0.97, bottom=0.05, top=0.93, hspace=0.35, wspace=0.25)
    return fig


def _plot_file(job):
    """File bytes of :func:`plot_key` of ``job = (fmt, frame, key, keys, title)``."""
    from lunarnav.io import figure_bytes

    return figure_bytes(plot_key(*job[1:]), job[0])


def _stored(frame, keys):
    """The frame as written to CSV/Parquet: array values of a varied key as their TOML text."""
    out = frame.copy()
    for k in keys:
        if not all(_is_number(v) or isinstance(v, (bool, str)) for v in out[k]):
            out[k] = out[k].map(format_value)
    return out


def run(args):
    import io
    import math

    from lincov import studies
    from lincov.parallel import map_ordered, resolve_workers
    from lunarnav.io import atomic_write_bytes, write_csv

    variations = parse_varies(args.vary)
    workers = workers_of(args)
    sc = load_from_args(args)
    n = resolve_workers(workers, math.prod(len(v) for v in variations.values()))
    frame = studies.sweep(sc, variations, workers=n)  # checks every value before any run
    keys = list(variations)
    out = out_dir(args, os.path.join("out", f"sweep-{sc.name}"))
    stored = _stored(frame, keys)
    write_csv(stored, os.path.join(out, "sweep.csv"))
    buf = io.BytesIO()
    stored.to_parquet(buf, index=False)
    atomic_write_bytes(os.path.join(out, "sweep.parquet"), buf.getvalue())
    figures = [figure_file(args, f"sweep_{k}") for k in keys]
    jobs = [(args.figure_format, frame, k, keys,
             f"{sc.name}: 3-sigma navigation error against {k}") for k in keys]
    for name, data in zip(figures, map_ordered(_plot_file, jobs, workers=n)):  # a plot per core
        atomic_write_bytes(os.path.join(out, name), data)
    if args.json:
        print_json({"scenario": sc.name, "scenario_hash": sc.content_hash, "varied": keys,
                    "workers": n, "rows": frame.to_dict(orient="records")})
    else:
        from lunarnav.io import markdown_table

        print(markdown_table(stored), end="")
        print(f"{len(frame)} combinations on {n} worker{'s' if n > 1 else ''}; written to "
              f"{out}/ (sweep.csv, sweep.parquet, {', '.join(figures)})")
    return 0
