"""The ``lunarnav`` command line: the top layer (docs/architecture.md).

:mod:`lunarnav_cli.main` builds the parser; each subcommand lives in its own module and
registers itself through ``add_parser(subparsers)`` and ``run(args) -> int``. Nothing in
the project imports this package; ``python -m lunarnav`` and the ``lunarnav`` script
enter here.
"""
