"""``lunarnav scenario``: list the shipped scenarios, show one resolved in SI, print the schema.

Usage::

    lunarnav scenario list [--json]
    lunarnav scenario show NAME|PATH [--json] [--set KEY=VALUE ...]
    lunarnav scenario schema [--markdown]
    lunarnav scenario init FILE --from NAME|PATH [--set KEY=VALUE ...] [--force]
    lunarnav scenario diff A B [--set KEY=VALUE ...] [--json]

``list --json`` prints ``{"scenarios": [{"name", "description", "content_hash"}]}``.
``show`` prints one line per value: the SI field path, the SI value and unit, and the
key and value as written in the file. ``--json`` prints the resolved SI values as a JSON
object (non-finite numbers as the strings "inf"/"-inf"). ``--set`` applies an override
in the file's own units (the value is TOML; a bare word is a string: ``--set trn.region=III``).
``schema`` prints the JSON Schema (draft 2020-12) of a scenario file as written, or with
``--markdown`` the key table of ``docs/scenarios.md``.

``init`` writes a full scenario file to start from: every key of the ``--from`` scenario
(with the ``--set`` overrides), in the file's units, each under a comment with its meaning,
unit, allowed values and source (:func:`lunarnav.scenario.template.scenario_template`); it
loads as is, equal to its base (same content hash). An existing FILE is refused unless
``--force``. ``diff`` prints one line per written key whose value differs, ``key: A -> B``
in the files' own units (``(absent)`` for a key only one side has); ``--set`` applies to B
only, so ``diff high high --set KEY=V`` shows what the override changes. Exit 0 whether or
not they differ; ``--json`` prints ``{"a", "b", "differences": [{"key", "a", "b", "unit"}]}``.
"""

# Imports inside functions: the command line loads only what the command it runs needs,
# so that `lunarnav --help` and a bad option answer at once.

import json
import math
import os
import sys

from lunarnav.errors import InputError
from lunarnav.provenance import nominal_provenance
from lunarnav_cli._common import add_command, add_set_arg, load_from_args, print_json


def add_parser(subparsers):
    """Register ``scenario`` and its ``list`` / ``show`` / ``schema`` / ``init`` / ``diff``
    actions."""
    p = add_command(subparsers, "scenario", "list, show, start or compare scenarios",
                    "List the shipped scenarios, show one resolved in SI, print the schema "
                    "of scenario files, write a full commented file to start from, or list "
                    "the differences between two scenarios.",
                    ["lunarnav scenario list", "lunarnav scenario show high --json",
                     "lunarnav scenario schema > scenario.schema.json",
                     "lunarnav scenario init my.toml --from high",
                     "lunarnav scenario diff high my.toml"])
    actions = p.add_subparsers(dest="scenario_action", metavar="ACTION")
    actions.required = True
    lst = add_command(actions, "list", "list the shipped scenarios",
                      "List the shipped scenarios with their descriptions.",
                      ["lunarnav scenario list", "lunarnav scenario list --json"])
    lst.add_argument("--json", action="store_true",
                     help="print the scenarios (name, description, content_hash) as JSON")
    show = add_command(actions, "show", "print a scenario resolved in SI units",
                       "Print a scenario resolved in SI units, one line per value, with the key "
                       "and value as written.",
                       "lunarnav scenario show high --set trn.region=III --json | head")
    show.add_argument("scenario", metavar="NAME|PATH", help="shipped scenario name or path to a .toml file")
    show.add_argument("--json", action="store_true", help="print the resolved SI values as JSON")
    add_set_arg(show)
    schema = add_command(actions, "schema", "print the JSON Schema of a scenario file",
                         "Print the JSON Schema (draft 2020-12) of a scenario file as written "
                         "(keys with unit suffixes), or the Markdown key table of "
                         "docs/scenarios.md.", "lunarnav scenario schema --markdown")
    schema.add_argument("--markdown", action="store_true",
                        help="print the key table of docs/scenarios.md instead")
    init = add_command(actions, "init", "write a full, commented scenario file to edit",
                       "Write every key of a scenario (with --set applied) to FILE in the "
                       "file's units, each under a comment with its meaning, unit, allowed "
                       "values and source. The file loads as is and equals its base.",
                       ["lunarnav scenario init my.toml --from high",
                        "lunarnav scenario init alt2.toml --from low "
                        "--set sensors.altimeter.max_altitude_km=2 --force"])
    init.add_argument("file", metavar="FILE", help="path of the scenario file to write")
    init.add_argument("--from", dest="base", required=True, metavar="NAME|PATH",
                      help="scenario to start from: shipped name or path to a .toml file")
    init.add_argument("--force", action="store_true", help="overwrite FILE if it exists")
    add_set_arg(init)
    diff = add_command(actions, "diff", "list the keys whose values differ between scenarios",
                       "Print one line per written key whose value differs between A and B, "
                       "'key: A -> B' in the files' own units ((absent) where only one side "
                       "has the key). --set applies to B only. Exit 0 either way.",
                       ["lunarnav scenario diff high high-paper",
                        "lunarnav scenario diff high high --set sensors.altimeter.max_altitude_km=2",
                        "lunarnav scenario diff my.toml high --json"])
    diff.add_argument("a", metavar="A", help="shipped scenario name or path to a .toml file")
    diff.add_argument("b", metavar="B", help="shipped scenario name or path to a .toml file")
    diff.add_argument("--json", action="store_true", help="print the differences as JSON")
    add_set_arg(diff)
    p.set_defaults(func=run)
    return p


def format_value(v):
    """A value as text: ``true``/``false``, floats to 10 significant digits, ``[a, b]``."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return f"{v:.10g}"
    if isinstance(v, (tuple, list)):
        return "[" + ", ".join(format_value(x) for x in v) + "]"
    return str(v)


#: The ``[trajectory]`` fields a scenario flying a nominal file still uses: the name, the
#: site (set to the nominal's) and the TRN region length. The rest is the recipe that
#: builds a nominal (docs/trajectories.md), unused when the nominal comes from a file.
USED_WITH_NOMINAL = ("trajectory.name", "trajectory.site_latitude",
                     "trajectory.site_longitude", "trajectory.trn_region_duration")


def unused_with_nominal(scenario):
    """The SI paths of the recipe keys a scenario's nominal file makes unused (empty when
    the scenario builds its nominal)."""
    if not scenario.nominal_file:
        return []
    return [row[0] for row in scenario.table_rows()
            if row[0].startswith("trajectory.") and row[0] not in USED_WITH_NOMINAL]


def format_table(scenario):
    """The resolved scenario as aligned text lines (path, SI value, SI unit, as written);
    the recipe keys a nominal file makes unused are marked."""
    rows = []
    unused = set(unused_with_nominal(scenario))
    for si_path, si, si_unit, key, written, w_unit, three_sigma in scenario.table_rows():
        if si_path in ("name", "description"):
            continue  # in the header
        as_written = f"{key} = {format_value(written)}" + (f" {w_unit}" if w_unit else "")
        if three_sigma:
            as_written += " (3-sigma)"
        if si_path in unused:
            as_written += "  [unused: the nominal file is the trajectory]"
        rows.append((si_path, format_value(si), si_unit, as_written))
    gains = scenario.control_gains()
    rows.append(("derived.control.K_r", format_value(gains["K_r"]), "1/s^2", "wn^2"))
    rows.append(("derived.control.K_v", format_value(gains["K_v"]), "1/s", "2 zeta wn"))
    rows.append(("derived.control.K_theta_diag", format_value([float(x) for x in gains["K_theta"].diagonal()]),
                 "N*m/rad", "I wn^2"))
    rows.append(("derived.control.K_omega_diag", format_value([float(x) for x in gains["K_omega"].diagonal()]),
                 "N*m*s/rad", "2 zeta wn I"))
    header = ("FIELD (SI)", "VALUE", "UNIT", "AS WRITTEN")
    widths = [max(len(r[k]) for r in rows + [header]) for k in range(3)]
    lines = [f"scenario {scenario.name}: {scenario.description}",
             f"source: {scenario.source_path}",
             f"content sha256: {scenario.content_hash}",
             f"nominal: {nominal_provenance(scenario)}",
             ""]
    for r in [header] + rows:
        lines.append(f"{r[0]:<{widths[0]}}  {r[1]:>{widths[1]}}  {r[2]:<{widths[2]}}  {r[3]}".rstrip())
    return lines


def run_init(args):
    """``scenario init``: write the commented template of ``--from`` to FILE."""
    from lunarnav.io import atomic_write_text
    from lunarnav.scenario.template import scenario_template

    if os.path.isdir(args.file):
        raise InputError(f"{args.file}: is a directory; give the path of the file to write")
    if os.path.exists(args.file) and not args.force:
        raise InputError(f"{args.file}: exists; --force overwrites it")
    scenario = load_from_args(args, name=args.base)
    text = scenario_template(scenario)
    atomic_write_text(args.file, text)
    print(f"wrote {args.file}: scenario {scenario.name!r} from {args.base}, "
          f"{sum(1 for line in text.splitlines() if line and not line.startswith(('#', '[')))}"
          f" keys (content sha256 {scenario.content_hash[:12]})")
    return 0


def _json_value(v):
    """A written value for JSON: tuples as lists, non-finite numbers as "inf" / "-inf"."""
    if isinstance(v, (list, tuple)):
        return [_json_value(x) for x in v]
    if isinstance(v, float) and not math.isfinite(v):
        return str(v)
    return v


def run_diff(args):
    """``scenario diff``: the written keys that differ between A and B (``--set`` on B)."""
    from lunarnav.scenario import load_scenario
    from lunarnav.scenario.template import diff_lines, scenario_diff

    a = load_scenario(args.a)
    b = load_from_args(args, name=args.b)
    diff = scenario_diff(a, b)
    if args.json:
        out = {"a": {"scenario": args.a, "content_hash": a.content_hash},
               "b": {"scenario": args.b, "set": list(args.set), "content_hash": b.content_hash},
               "differences": [{"key": k, "a": _json_value(va), "b": _json_value(vb), "unit": u}
                               for k, va, vb, u in diff]}
        print_json(out)
    elif diff:
        sys.stdout.write("\n".join(diff_lines(diff)) + "\n")
    else:
        print(f"no difference ({args.a} and {args.b}"
              f"{' with --set' if args.set else ''} hold the same values)", file=sys.stderr)
    return 0


def run(args):
    """Run ``scenario list``, ``show``, ``schema``, ``init`` or ``diff``; returns the exit
    code."""
    from lunarnav.scenario import (available_scenarios, load_scenario, scenario_json_schema,
                                   scenario_markdown)

    if args.scenario_action == "init":
        return run_init(args)
    if args.scenario_action == "diff":
        return run_diff(args)

    if args.scenario_action == "schema":
        if args.markdown:
            sys.stdout.write(scenario_markdown())
        else:
            json.dump(scenario_json_schema(), sys.stdout, indent=2, ensure_ascii=False)
            sys.stdout.write("\n")
        return 0
    if args.scenario_action == "list":
        shipped = [load_scenario(name) for name in available_scenarios()]
        if args.json:
            print_json({"scenarios": [{"name": s.name, "description": s.description,
                                       "content_hash": s.content_hash} for s in shipped]})
        else:
            for s in shipped:
                print(f"{s.name:<10} {s.description}")
        return 0
    scenario = load_from_args(args)
    if args.json:
        out = {"name": scenario.name, "source_path": scenario.source_path,
               "content_hash": scenario.content_hash, "nominal": nominal_provenance(scenario),
               "unused_with_nominal": unused_with_nominal(scenario),
               "values": scenario.to_dict()}
        print_json(out)
    else:
        sys.stdout.write("\n".join(format_table(scenario)) + "\n")
    return 0
