"""The ``lunarnav`` command line.

Each subcommand lives in its own module and registers itself through
``add_parser(subparsers)`` and ``run(args) -> int``; heavy imports happen inside
``run`` so that ``lunarnav --help`` stays fast.
"""

import argparse
import importlib
import sys

#: subcommand name -> module providing ``add_parser`` and ``run``
COMMANDS = {
    "scenario": "lunarnav.commands.scenario",
    "trajectory": "lunarnav.commands.trajectory",
    "mc": "lunarnav.commands.mc",
    "lincov": "lunarnav.commands.lincov",
    "budget": "lunarnav.commands.budget",
    "study": "lunarnav.commands.study",
    "validate": "lunarnav.commands.validate",
}


def build_parser():
    parser = argparse.ArgumentParser(
        prog="lunarnav",
        description="Monte Carlo and linear covariance analysis of lunar powered descent navigation.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name, modname in COMMANDS.items():
        mod = importlib.import_module(modname)
        mod.add_parser(sub)
    return parser


def main(argv=None):
    parser = build_parser()
    args = parser.parse_args(argv)
    from lunarnav.scenario import ScenarioError

    try:
        return int(args.func(args) or 0)
    except ScenarioError as exc:
        print(f"lunarnav {args.command}: scenario error: {exc}", file=sys.stderr)
        return 2
    except (ValueError, FileNotFoundError) as exc:
        print(f"lunarnav {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
