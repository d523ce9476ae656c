"""Arguments shared by the computing subcommands."""

import os


def add_scenario_args(p, out_default):
    """``--scenario``, ``--set``, ``--out``, ``--json`` on a subcommand parser."""
    p.add_argument("--scenario", required=True,
                   help="shipped scenario name (high, low) or path to a scenario TOML file")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a dotted scenario key in the file's units, value as TOML "
                        "(repeatable), e.g. --set sensors.altimeter.max_altitude_km=2")
    p.add_argument("--out", default=None, help=f"output directory (default: {out_default})")
    p.add_argument("--json", action="store_true", help="print the summary as JSON on stdout")


def load_from_args(args):
    """The scenario named by ``--scenario`` with the ``--set`` overrides applied."""
    from lunarnav.commands.scenario import _parse_sets
    from lunarnav.scenario import load_scenario

    sc = load_scenario(args.scenario)
    sets = _parse_sets(args.set)
    return sc.with_overrides(sets) if sets else sc


def out_dir(args, default):
    path = args.out or default
    os.makedirs(path, exist_ok=True)
    return path
