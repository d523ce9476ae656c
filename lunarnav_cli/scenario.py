"""``lunarnav scenario``: list the shipped scenarios, show one resolved in SI, print the schema.

Usage::

    lunarnav scenario list
    lunarnav scenario show NAME|PATH [--json] [--set KEY=VALUE ...]
    lunarnav scenario schema [--markdown]

``show`` prints one line per value: the SI field path, the SI value and unit, and the
key and value as written in the file. ``--json`` prints the resolved SI values as a JSON
object (non-finite numbers as the strings "inf"/"-inf"). ``--set`` applies an override
in the file's own units (the value is TOML; a bare word is a string: ``--set trn.region=III``).
``schema`` prints the JSON Schema (draft 2020-12) of a scenario file as written, or with
``--markdown`` the key table of ``docs/scenarios.md``.
"""

import json
import sys

from lunarnav_cli._common import add_command, add_set_arg, apply_sets


def add_parser(subparsers):
    """Register ``scenario`` and its ``list`` / ``show`` / ``schema`` actions."""
    p = add_command(subparsers, "scenario", "list or show scenarios, print their schema",
                    "List the shipped scenarios, show one resolved in SI, or print the schema "
                    "of scenario files.",
                    ["lunarnav scenario list", "lunarnav scenario show high --json",
                     "lunarnav scenario schema > scenario.schema.json"])
    actions = p.add_subparsers(dest="scenario_action", metavar="ACTION")
    actions.required = True
    add_command(actions, "list", "list the shipped scenarios",
                "List the shipped scenarios with their descriptions.", "lunarnav scenario list")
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
    p.set_defaults(func=run)
    return p


def _fmt_value(v):
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return f"{v:.10g}"
    if isinstance(v, (tuple, list)):
        return "[" + ", ".join(_fmt_value(x) for x in v) + "]"
    return str(v)


def format_table(scenario):
    """The resolved scenario as aligned text lines (path, SI value, SI unit, as written)."""
    rows = []
    for si_path, si, si_unit, key, written, w_unit, three_sigma in scenario.table_rows():
        if si_path in ("name", "description"):
            continue  # in the header
        as_written = f"{key} = {_fmt_value(written)}" + (f" {w_unit}" if w_unit else "")
        if three_sigma:
            as_written += " (3-sigma)"
        rows.append((si_path, _fmt_value(si), si_unit, as_written))
    gains = scenario.control_gains()
    rows.append(("derived.control.K_r", _fmt_value(gains["K_r"]), "1/s^2", "wn^2"))
    rows.append(("derived.control.K_v", _fmt_value(gains["K_v"]), "1/s", "2 zeta wn"))
    rows.append(("derived.control.K_theta_diag", _fmt_value([float(x) for x in gains["K_theta"].diagonal()]),
                 "N*m/rad", "I wn^2"))
    rows.append(("derived.control.K_omega_diag", _fmt_value([float(x) for x in gains["K_omega"].diagonal()]),
                 "N*m*s/rad", "2 zeta wn I"))
    header = ("FIELD (SI)", "VALUE", "UNIT", "AS WRITTEN")
    widths = [max(len(r[k]) for r in rows + [header]) for k in range(3)]
    lines = [f"scenario {scenario.name}: {scenario.description}",
             f"source: {scenario.source_path}",
             f"content sha256: {scenario.content_hash}",
             ""]
    for r in [header] + rows:
        lines.append(f"{r[0]:<{widths[0]}}  {r[1]:>{widths[1]}}  {r[2]:<{widths[2]}}  {r[3]}".rstrip())
    return lines


def run(args):
    """Run ``scenario list``, ``show`` or ``schema``; returns the exit code."""
    from lunarnav.scenario import (available_scenarios, load_scenario, scenario_json_schema,
                                   scenario_markdown)

    if args.scenario_action == "schema":
        if args.markdown:
            sys.stdout.write(scenario_markdown())
        else:
            json.dump(scenario_json_schema(), sys.stdout, indent=2, ensure_ascii=False)
            sys.stdout.write("\n")
        return 0
    if args.scenario_action == "list":
        for name in available_scenarios():
            s = load_scenario(name)
            print(f"{name:<10} {s.description}")
        return 0
    scenario = apply_sets(load_scenario(args.scenario), args.set)
    if args.json:
        out = {"name": scenario.name, "source_path": scenario.source_path,
               "content_hash": scenario.content_hash, "values": scenario.to_dict()}
        json.dump(out, sys.stdout, indent=2, sort_keys=False, allow_nan=False)
        sys.stdout.write("\n")
    else:
        sys.stdout.write("\n".join(format_table(scenario)) + "\n")
    return 0
