"""Packaging metadata: SPDX license with its file, the version written once, the citation."""

import importlib.metadata
import re
import tomllib
from pathlib import Path

import lunarnav

ROOT = Path(__file__).resolve().parents[1]
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))


def test_license_is_an_spdx_expression_with_its_file():
    project = PYPROJECT["project"]
    assert project["license"] == "MIT" and project["license-files"] == ["LICENSE"]
    assert (ROOT / "LICENSE").read_text(encoding="utf-8").startswith("MIT License\n")
    assert not any(c.startswith("License ::") for c in project["classifiers"])
    # PEP 639 license expressions need setuptools 77 or later
    (req,) = [r for r in PYPROJECT["build-system"]["requires"] if r.startswith("setuptools")]
    major = int(re.fullmatch(r"setuptools>=(\d+)(\.\d+)*", req).group(1))
    assert major >= 77


def test_version_is_written_once():
    project = PYPROJECT["project"]
    assert "version" not in project and "version" in project["dynamic"]
    assert PYPROJECT["tool"]["setuptools"]["dynamic"]["version"] == {
        "attr": "lunarnav.__version__"}
    assert re.fullmatch(r"\d+\.\d+\.\d+", lunarnav.__version__)
    assert importlib.metadata.version("lunarnav") == lunarnav.__version__
    for f in ("CITATION.cff", "README.md"):
        assert lunarnav.__version__ not in (ROOT / f).read_text(encoding="utf-8"), f


def test_citation_names_the_software_and_the_paper():
    cff = (ROOT / "CITATION.cff").read_text(encoding="utf-8")
    assert cff.startswith("cff-version: 1.2.0\n") and "\ntype: software\n" in cff
    assert "license: MIT" in cff
    assert 'title: "Linear Covariance Analysis for Powered Lunar Descent and Landing"' in cff
    for word in ("family-names: Geller", "family-names: Christensen",
                 'journal: "Journal of Spacecraft and Rockets"', "year: 2009"):
        assert word in cff, word
    assert (ROOT / "CHANGELOG.md").read_text(encoding="utf-8").startswith("# Changelog\n")


def _quick_start():
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    block = text.split("## Quick start", 1)[1].split("```bash\n", 1)[1].split("```", 1)[0]
    return [line for line in block.splitlines() if line.strip()]


def test_quick_start_line_1_runs_the_validation_and_line_2_is_ci_s_test_line():
    """Two lines: the first installs and runs ``lunarnav validate`` on the default scenario
    with options the command accepts; the second is the test line .ci/run runs verbatim."""
    import shlex

    from lunarnav_cli.main import build_parser

    lines = _quick_start()
    assert len(lines) == 2, lines
    install, _, command = lines[0].rpartition(" && ")
    assert install.endswith("pip install -e .")
    argv = shlex.split(command)
    assert argv[:2] == ["lunarnav", "validate"]
    args = build_parser().parse_args(argv[1:])
    assert args.scenario in (None, "high") and int(args.runs) >= 10 and args.out
    assert lines[1] in (ROOT / ".ci" / "run").read_text(encoding="utf-8").splitlines()
