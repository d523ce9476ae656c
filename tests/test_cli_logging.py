"""Messages through logging with -q / -v on every command; the progress bar only on a
terminal unless --progress; one default worker count (the CPU affinity) everywhere."""

import argparse
import ast
import io
import logging
import os
from pathlib import Path

import pytest

from lunarnav import cores
from lunarnav_cli import _log
from lunarnav_cli import main as cli

ROOT = Path(__file__).resolve().parents[1]


def _leaf_parsers(parser, path=()):
    subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    if not subs:
        yield path, parser
        return
    for name, p in subs[0].choices.items():
        yield from _leaf_parsers(p, path + (name,))


def test_every_command_takes_q_and_v():
    leaves = list(_leaf_parsers(cli.build_parser()))
    assert len(leaves) >= 15
    for path, p in leaves:
        opts = {s for a in p._actions for s in a.option_strings}
        assert {"-q", "-v", "--quiet", "--verbose"} <= opts, path


@pytest.mark.parametrize("argv, level", [
    ([], logging.INFO), (["-q"], logging.WARNING), (["-qq"], logging.ERROR),
    (["-v"], logging.DEBUG), (["-q", "-v"], logging.INFO)])
def test_q_and_v_set_the_level_of_the_project_loggers(capsys, argv, level):
    for where in ("before", "after"):     # lunarnav -q scenario list / ... list -q
        args = argv + ["scenario", "list"] if where == "before" else ["scenario", "list"] + argv
        assert cli.main(args) == 0
        for name in _log.PROJECT_LOGGERS:
            assert logging.getLogger(name).getEffectiveLevel() == level, (args, name)
        err = capsys.readouterr().err
        assert ("lunarnav scenario: " in err) is (level == logging.DEBUG), err


def test_messages_follow_the_level(capsys):
    """A package's message reaches stderr at the default level and not under -q."""
    cli.main(["scenario", "list"])
    capsys.readouterr()
    logging.getLogger("validation.trn_mc").info("a progress line")
    logging.getLogger("validation.campaign").warning("a stored run flown again")
    assert capsys.readouterr().err == "a progress line\na stored run flown again\n"
    cli.main(["scenario", "list", "-q"])
    capsys.readouterr()
    logging.getLogger("validation.trn_mc").info("a progress line")
    logging.getLogger("validation.campaign").warning("a stored run flown again")
    assert capsys.readouterr().err == "a stored run flown again\n"
    cli.main(["scenario", "list"])  # handlers replaced, never stacked
    assert sum(isinstance(h, _log._Stderr)
               for h in logging.getLogger("validation").handlers) == 1


@pytest.mark.parametrize("argv, expected", [
    ([], None), (["--progress"], True), (["--no-progress"], False), (["-q"], False),
    (["-q", "--progress"], True)])
def test_progress_option(argv, expected):
    p = argparse.ArgumentParser()
    _log.add_verbosity_args(p)
    _log.add_progress_args(p)
    assert _log.progress_of(p.parse_args(argv)) is expected


class _OneRun:
    workers = 1

    def map_runs(self, task, todo):
        for k in todo:
            yield k, {"status": 0}


class _Tally:
    failures = {}

    def add(self, k, rec):
        pass


class _Stream(io.StringIO):
    def __init__(self, tty):
        super().__init__()
        self.tty = tty

    def isatty(self):
        return self.tty


@pytest.mark.parametrize("progress, tty, drawn", [
    (None, False, False), (None, True, True), (True, False, True), (False, True, False)])
def test_the_campaign_bar_is_drawn_on_a_terminal_or_on_request(monkeypatch, progress, tty,
                                                                drawn):
    from validation import campaign_run

    err = _Stream(tty)
    monkeypatch.setattr(campaign_run.sys, "stderr", err)
    campaign_run._fly(_OneRun(), None, [0, 1, 2], _Tally(), 3, progress)
    assert ("3/3" in err.getvalue()) is drawn, err.getvalue()


def test_one_worker_default_the_cpu_affinity(monkeypatch):
    from lincov import parallel
    from lunarnav_cli.mc import parse_options
    from validation.executors import LocalProcessExecutor

    assert cores.default_workers() == len(os.sched_getaffinity(0))
    assert parallel.default_workers is cores.default_workers
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0})   # a one-core slot
    monkeypatch.setattr(os, "cpu_count", lambda: 64)
    args = cli.build_parser().parse_args(["mc", "--scenario", "high", "--runs", "4",
                                          "--out", "unused"])
    assert parse_options(args)["workers"] == 1
    assert LocalProcessExecutor().workers == 1
    assert parallel.resolve_workers(None, 100) == 1


def test_no_other_worker_default_in_the_package():
    """os.cpu_count() is read only by lunarnav.cores (where the affinity is unknown)."""
    found = []
    for pkg in ("lunarnav", "lunarnav_cli", "lincov", "validation", "truth_sim",
                "flight_sw", "trajectory"):
        for path in (ROOT / pkg).rglob("*.py"):
            for n in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
                if (isinstance(n, ast.Attribute) and n.attr == "cpu_count"
                        and path.name != "cores.py"):
                    found.append(f"{path.relative_to(ROOT)}:{n.lineno}")
    assert not found, found
