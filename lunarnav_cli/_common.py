"""Arguments, scenario overrides and exit codes shared by the subcommands."""

# Imports inside functions: the command line loads only what the command it runs needs,
# so that `lunarnav --help` and a bad option answer at once.

import argparse
import os
import sys

from lunarnav.errors import InputError
from lunarnav_cli._log import add_verbosity_args

#: Exit codes of every subcommand (README, "Exit codes").
EXIT_OK = 0            # done; verdict agree / confirmed (inconclusive: 0 with a warning)
EXIT_VERDICT = 1       # verdict disagree / lincov optimistic / lincov conservative
EXIT_USAGE = 2         # bad option, scenario field or campaign folder
EXIT_RUNS_FAILED = 3   # more Monte Carlo runs failed than --max-failed allows
EXIT_WORKERS_LOST = 4  # distributed workers lost: the same command resumes
EXIT_ENVIRONMENT = 5   # no space left, read-only / vanished / forbidden folder: path and what was kept
EXIT_FAULT = 70        # unexpected exception (a bug or a numerical failure): traceback shown
EXIT_INTERRUPTED = 130  # Ctrl-C

#: Default of ``--max-failed``: the fraction of runs that may fail before exit code 3.
MAX_FAILED_DEFAULT = 0.01


class HelpFormatter(argparse.HelpFormatter):
    """Wraps one-paragraph texts, keeps texts with line breaks (examples) as written."""

    def _fill_text(self, text, width, indent):
        if "\n" in text:
            return "\n".join(indent + line for line in text.splitlines())
        return super()._fill_text(text, width, indent)


def add_command(subparsers, name, help, description, examples):
    """A subcommand parser whose ``--help`` ends with example command lines."""
    lines = [examples] if isinstance(examples, str) else list(examples)
    epilog = "example" + ("s" if len(lines) > 1 else "") + ":\n" + "\n".join(
        f"  {x}" for x in lines)
    p = subparsers.add_parser(name, help=help, description=description, epilog=epilog,
                              formatter_class=HelpFormatter)
    add_verbosity_args(p)
    return p


def add_set_arg(p):
    """``--set KEY=VALUE`` (repeatable) and ``--nominal DIR`` on a parser whose command
    takes a scenario."""
    p.add_argument("--nominal", default=None, metavar="DIR",
                   help="fly this nominal trajectory instead of the scenario's own: a folder "
                        "written by lunarnav trajectory import (or lunarnav trajectory), or its "
                        "nominal.csv; the landing site, name and vehicle are the nominal's, and "
                        "the vehicle is checked against it (docs/own_lander.md)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a dotted scenario key in the file's units (repeatable); the "
                        "value is TOML, a bare word is a string: --set trn.region=III, "
                        "--set sensors.altimeter.max_altitude_km=2")


def add_scenario_arg(p, default=None):
    """``--scenario NAME|PATH`` (required unless a ``default`` is given)."""
    p.add_argument("--scenario", required=default is None, default=default,
                   help="shipped scenario name (lunarnav scenario list: high, low, high-paper, "
                        "low-paper) or path to a scenario TOML file"
                        + (f"; default {default}" if default else ""))


def nonneg_int(text, option):
    """``text`` as an integer >= 0 (raises InputError naming ``option``)."""
    try:
        v = int(text)
    except ValueError:
        raise InputError(f"{option}: expected an integer, got {text!r}") from None
    if v < 0:
        raise InputError(f"{option} must be >= 0, got {v}")
    return v


def add_scenario_args(p, out_default):
    """``--scenario``, ``--set``, ``--out``, ``--json`` on a subcommand parser."""
    add_scenario_arg(p)
    add_set_arg(p)
    p.add_argument("--out", default=None, help=f"output directory (default: {out_default})")
    p.add_argument("--json", action="store_true", help="print the summary as JSON on stdout")


def add_max_failed_arg(p):
    """``--max-failed FRACTION``: runs allowed to fail before exit code 3."""
    p.add_argument("--max-failed", dest="max_failed", default=str(MAX_FAILED_DEFAULT),
                   metavar="FRACTION",
                   help="fraction of Monte Carlo runs that may fail (NaN, divergence, "
                        f"exception) before the command exits with code {EXIT_RUNS_FAILED} "
                        f"(default {MAX_FAILED_DEFAULT:g})")


def max_failed_of(args):
    """``--max-failed`` as a float in [0, 1] (raises InputError naming the option)."""
    try:
        v = float(args.max_failed)
    except ValueError:
        raise InputError(f"--max-failed: expected a fraction in [0, 1], got "
                         f"{args.max_failed!r}") from None
    if not 0.0 <= v <= 1.0:
        raise InputError(f"--max-failed must lie in [0, 1], got {args.max_failed}")
    return v


def runs_failed_code(command, failed, total, max_failed):
    """Exit code 3 (with a message on stderr) when more than ``max_failed`` of ``total``
    runs failed, else None."""
    if total and failed > max_failed * total:
        print(f"lunarnav {command}: {failed} of {total} runs failed, more than --max-failed "
              f"{max_failed:g} allows (exit code {EXIT_RUNS_FAILED})", file=sys.stderr)
        return EXIT_RUNS_FAILED
    return None


def verdict_code(command, verdict, no_fail=False):
    """Exit code of a verdict: 0 for agree / confirmed and (with a warning on stderr) for
    inconclusive, 1 for a disagreement unless ``--no-fail``."""
    if verdict in ("agree", "confirmed"):
        return EXIT_OK
    if verdict == "inconclusive":
        print(f"lunarnav {command}: warning: verdict inconclusive (too few runs to decide); "
              "exit code 0", file=sys.stderr)
        return EXIT_OK
    return EXIT_OK if no_fail else EXIT_VERDICT


def add_no_fail_arg(p):
    p.add_argument("--no-fail", action="store_true",
                   help=f"exit 0 whatever the verdict (default: {EXIT_VERDICT} when Monte "
                        "Carlo and LinCov disagree)")


def _toml_value(key, text):
    """A ``--set`` value: TOML (numbers, booleans, arrays, quoted strings), else the bare
    word as a string (``III``, ``none``)."""
    import tomllib

    text = text.strip()
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        if not text or text[0] in "[{\"'" or any(c.isspace() for c in text):
            raise InputError(f"{key}: cannot parse {text!r} as a TOML value (a number, "
                             "true/false, [array], \"string\" or a bare word)") from None
        return text


def split_assignment(item, option, form):
    """``"KEY=TEXT"`` -> ``(key, text)``, the key stripped; InputError naming ``option``
    and the expected ``form`` when there is no ``=`` or no key."""
    key, sep, text = item.partition("=")
    key = key.strip()
    if not sep or not key:
        raise InputError(f"{option} {item!r}: expected {form}")
    return key, text


def parse_sets(items):
    """``["KEY=VALUE", ...]`` -> ``{key: value}`` (raises InputError naming the key)."""
    out = {}
    for item in items:
        key, text = split_assignment(item, "--set", "KEY=VALUE")
        out[key] = _toml_value(key, text)
    return out


def apply_sets(scenario, items):
    """``scenario`` with the ``--set`` overrides applied (itself when there are none)."""
    sets = parse_sets(items)
    return scenario.with_overrides(sets) if sets else scenario


def load_from_args(args, name=None):
    """The scenario named by ``--scenario`` (or ``name``), flying ``--nominal`` when given,
    with the ``--set`` overrides."""
    from lunarnav.scenario import load_scenario

    scenario = load_scenario(args.scenario if name is None else name)
    if getattr(args, "nominal", None):
        from trajectory.importer import with_nominal

        scenario = with_nominal(scenario, args.nominal)
    return apply_sets(scenario, args.set)


def out_dir(args, default):
    path = args.out or default
    os.makedirs(path, exist_ok=True)
    return path


def add_figure_format_arg(p):
    """``--figure-format png|svg|pdf`` on a command that writes figures."""
    from lunarnav.io import FIGURE_FORMATS

    p.add_argument("--figure-format", dest="figure_format", choices=tuple(FIGURE_FORMATS),
                   default="png",
                   help="file format of the figures written: png (default), svg or pdf "
                        "(vector; the HTML report embeds svg and pdf figures too)")


def figure_file(args, stem):
    """The file name of the figure ``stem`` in the ``--figure-format`` of ``args``."""
    return f"{stem}.{args.figure_format}"


def add_workers_arg(p, what):
    """``--workers N`` (default: every local core) on a command of independent LinCov runs."""
    p.add_argument("--workers", default=None, metavar="N",
                   help=f"processes the {what} are spread over (default: the cores this "
                        "process may run on, its CPU affinity; "
                        "1 runs in this process); the results do not depend on it")


def workers_of(args):
    """``--workers`` as an integer >= 1, or None (the cores of the CPU affinity)."""
    if args.workers is None:
        return None
    workers = nonneg_int(args.workers, "--workers")
    if workers < 1:
        raise InputError("--workers must be >= 1")
    return workers


def print_json(obj):
    """The one ``--json`` style of every command: one line of JSON on stdout."""
    import json

    print(json.dumps(obj))
