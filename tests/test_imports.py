"""The flight software never imports the truth simulator."""

import ast
import pathlib
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]
FLIGHT = ROOT / "flight_sw"


def _imported_modules(path):
    tree = ast.parse(path.read_text(), filename=str(path))
    names = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.extend(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # relative import inside flight_sw
                names.append("flight_sw." + (node.module or ""))
            else:
                names.append(node.module or "")
        elif isinstance(node, ast.Call) and getattr(node.func, "attr", getattr(
                node.func, "id", "")) in ("import_module", "__import__"):
            names.extend(a.value for a in node.args if isinstance(a, ast.Constant)
                         and isinstance(a.value, str))
    return names


def test_flight_sources_do_not_import_truth_sim():
    files = sorted(FLIGHT.rglob("*.py"))
    assert files, "no flight software sources found"
    offenders = {}
    for f in files:
        bad = [m for m in _imported_modules(f) if m == "truth_sim" or m.startswith("truth_sim.")]
        if bad:
            offenders[str(f.relative_to(ROOT))] = bad
    assert not offenders, f"flight software imports the truth simulator: {offenders}"


def test_checker_sees_truth_imports(tmp_path):
    # the AST check itself can fail
    f = tmp_path / "m.py"
    f.write_text("import numpy\nfrom truth_sim.dynamics import x\nimport truth_sim as t\n")
    assert _imported_modules(f).count("truth_sim.dynamics") == 1
    assert "truth_sim" in _imported_modules(f)


def _loaded_after(code, packages):
    """Top-level ``packages`` (or their submodules) loaded by ``code`` in a fresh interpreter."""
    probe = (f"{code}\nimport sys\nprint(sorted({{m.split('.')[0] for m in sys.modules}}"
             f" & set({list(packages)!r})))\n")
    out = subprocess.run([sys.executable, "-c", probe], cwd=ROOT, capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    return out.stdout.strip()


def test_import_flight_sw_leaves_truth_sim_unloaded():
    code = "import flight_sw, flight_sw.navigation, flight_sw.starcam, flight_sw.control"
    assert _loaded_after(code, ["truth_sim"]) == "[]"


def test_command_line_parser_loads_no_numerical_library():
    """Building every subcommand's parser imports no numpy/numba/scipy: ``lunarnav --help``
    answers at once, and a campaign's fork server starts while the parent is still importing."""
    code = "from lunarnav.cli import build_parser\nbuild_parser()"
    assert _loaded_after(code, ["numpy", "numba", "scipy", "pandas", "matplotlib"]) == "[]"


def test_plotting_modules_leave_the_matplotlib_backend_alone():
    """Importing the plotting modules and drawing a figure neither loads pyplot nor changes
    the backend a notebook or script has chosen."""
    code = ("import matplotlib\nmatplotlib.use('svg')\n"
            "import lincov.plots, lincov.trn_study, validation.report, lunarnav.io\n"
            "import lunarnav.commands.trajectory, lunarnav.commands.study\n"
            "from validation.report import draw_ellipse\nfrom matplotlib.figure import Figure\n"
            "fig = Figure()\ndraw_ellipse(fig.add_subplot(), [[2.0, 0.5], [0.5, 1.0]])\n"
            "lunarnav.io.figure_png(fig)\n"
            "import pandas as pd, lincov.paper as lp\n"
            "rows = pd.DataFrame({'row': ['a'], 'checkpoint': ['pdi'], 'ratio': [1.1]})\n"
            "lunarnav.io.figure_png(lp.plot_ratios({'table5': rows}, 'high'))\n"
            "import sys\nprint(matplotlib.get_backend(), 'matplotlib.pyplot' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["svg", "False"]
