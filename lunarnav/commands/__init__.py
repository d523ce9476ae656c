"""Subcommands of the ``lunarnav`` command line (one module each)."""
