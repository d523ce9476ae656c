"""The layers of the code (docs/architecture.md), checked on every import statement.

From the bottom: the ground (:mod:`lunarnav`: constants, frames, rotations, state layout,
scenarios, shared model equations), the models (truth in ``truth_sim``, flight software in
``flight_sw``), trajectory design (``trajectory``), the two engines (the Monte Carlo
in ``truth_sim.kernel`` and ``truth_sim.simulator``, LinCov in ``lincov``), validation, and
the command line (``lunarnav_cli``) on top. A module imports its own layer or those below,
never one above. Three rules inside a layer: the flight software never imports the truth models and
the truth models never import the flight software; the two engines never import each other.
Every import counts, inside functions included, and ``importlib.import_module("...")``
with a literal name.
"""

import ast
import pathlib
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]

#: (layer, module prefixes), bottom first; the longest matching prefix decides
LAYERS = (
    ("ground", ("lunarnav",)),
    ("models", ("truth_sim", "flight_sw")),
    ("design", ("trajectory",)),
    ("engines", ("truth_sim.kernel", "truth_sim.simulator", "truth_sim.preload", "lincov")),
    ("validation", ("validation",)),
    ("commands", ("lunarnav_cli", "lunarnav.__main__")),
)
PACKAGES = ("lunarnav", "truth_sim", "flight_sw", "trajectory", "lincov", "validation",
            "lunarnav_cli")
#: (importer prefix, imported prefix): forbidden although the layers would allow it
APART = (
    ("flight_sw", "truth_sim"),
    ("truth_sim", "flight_sw"),
    ("lincov", "truth_sim.kernel"),
    ("lincov", "truth_sim.simulator"),
    ("lincov", "truth_sim.preload"),
    ("truth_sim.kernel", "lincov"),
    ("truth_sim.simulator", "lincov"),
    ("truth_sim.preload", "lincov"),
)
#: importers exempt from an APART rule: the Monte Carlo engine closes the loop around the
#: flight software, which is what it is for
CLOSES_THE_LOOP = ("truth_sim.kernel", "truth_sim.simulator", "truth_sim.preload")


def _matches(module, prefix):
    return module == prefix or module.startswith(prefix + ".")


def layer_of(module):
    """Index of ``module``'s layer in :data:`LAYERS` (None: not a project module)."""
    best, length = None, -1
    for k, (_, prefixes) in enumerate(LAYERS):
        for p in prefixes:
            if _matches(module, p) and len(p) > length:
                best, length = k, len(p)
    return best


def module_name(path, root=ROOT):
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def imported_modules(path, module):
    """Every module named by an import in ``path`` (the source of ``module``)."""
    tree = ast.parse(path.read_text(), filename=str(path))
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    names = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.extend(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                parts = package.split(".")
                base = parts[:len(parts) - node.level + 1]
                stem = ".".join(base + ([node.module] if node.module else []))
            else:
                stem = node.module or ""
            names.append(stem)
            # ``from pkg import submodule`` names the submodule
            names.extend(f"{stem}.{a.name}" for a in node.names if a.name != "*")
        elif isinstance(node, ast.Call) and getattr(node.func, "attr", getattr(
                node.func, "id", "")) in ("import_module", "__import__"):
            names.extend(a.value for a in node.args if isinstance(a, ast.Constant)
                         and isinstance(a.value, str))
    return names


def _is_module(name, root):
    path = root.joinpath(*name.split("."))
    return path.with_suffix(".py").is_file() or (path / "__init__.py").is_file()


def _apart(me, name):
    if me.startswith(CLOSES_THE_LOOP) and name.startswith("flight_sw"):
        return False
    return any(_matches(me, a) and _matches(name, b) for a, b in APART)


def violations(root=ROOT, packages=PACKAGES):
    """``{importer: [imported, ...]}`` for every import that breaks a layer or a rule."""
    found = {}
    for pkg in packages:
        for path in sorted((root / pkg).rglob("*.py")):
            me = module_name(path, root)
            mine = layer_of(me)
            bad = []
            for name in imported_modules(path, me):
                if name.split(".")[0] not in packages or not _is_module(name, root):
                    continue  # another library, or an attribute named by ``from x import y``
                if layer_of(name) > mine or _apart(me, name):
                    bad.append(name)
            if bad:
                found[me] = sorted(set(bad))
    return found


def test_every_import_respects_the_layers():
    assert violations() == {}


def test_every_project_module_has_a_layer():
    for pkg in PACKAGES:
        for path in (ROOT / pkg).rglob("*.py"):
            assert layer_of(module_name(path)) is not None, path


def test_the_code_identity_covers_every_layer():
    from lunarnav import provenance

    assert set(provenance.PACKAGES) == set(PACKAGES)


@pytest.mark.parametrize("importer, source, offender", [
    ("lunarnav/frames.py", "import lincov.engine\n", "lincov.engine"),
    ("lunarnav/frames.py", "def f():\n    from validation import campaign\n",
     "validation.campaign"),
    ("flight_sw/ekf.py", "from truth_sim.dynamics import x\n", "truth_sim.dynamics"),
    ("flight_sw/ekf.py", "import truth_sim as t\n", "truth_sim"),
    ("truth_sim/dynamics.py", "import flight_sw.navigation as n\n", "flight_sw.navigation"),
    ("trajectory/design.py", "from truth_sim import simulator\n", "truth_sim.simulator"),
    ("lincov/model.py", "from truth_sim.simulator import prepare\n", "truth_sim.simulator"),
    ("truth_sim/simulator.py", "import importlib\nimportlib.import_module('lincov.model')\n",
     "lincov.model"),
    ("validation/report.py", "from lunarnav_cli import _common\n", "lunarnav_cli._common"),
    ("lincov/engine.py", "from . import studies\nfrom ..validation import harness\n",
     "validation.harness"),
])
def test_checker_finds_each_kind_of_breach(tmp_path, importer, source, offender):
    """The check can fail: a copy of the tree with one bad import is caught, naming it."""
    for pkg in PACKAGES:
        for path in (ROOT / pkg).rglob("*.py"):
            dest = tmp_path / path.relative_to(ROOT)
            dest.parent.mkdir(parents=True, exist_ok=True)
            dest.write_bytes(path.read_bytes())
    target = tmp_path / importer
    target.write_text(target.read_text() + "\n" + source)
    found = violations(tmp_path)
    me = module_name(target, tmp_path)
    assert list(found) == [me] and offender in found[me]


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
    code = "from lunarnav_cli.main import build_parser\nbuild_parser()"
    assert _loaded_after(code, ["numpy", "numba", "scipy", "pandas", "matplotlib"]) == "[]"


def test_plotting_modules_leave_the_matplotlib_backend_alone():
    """Importing the plotting modules and drawing a figure neither loads pyplot nor changes
    the backend a notebook or script has chosen."""
    code = ("import matplotlib\nmatplotlib.use('svg')\n"
            "import lincov.plots, lincov.trn_study, validation.report, lunarnav.io\n"
            "import lunarnav_cli.trajectory, lunarnav_cli.study\n"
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


def test_readme_layout_table_matches_the_tree():
    """README's layout table names exactly the project's top-level folders."""
    import re

    text = (ROOT / "README.md").read_text()
    section = text.split("## Layout", 1)[1].split("\n## ", 1)[0]
    listed = set(re.findall(r"^\| `([\w.]+)/` \|", section, flags=re.M))
    tree = {p.name for p in ROOT.iterdir() if p.is_dir() and (
        (p / "__init__.py").is_file() or p.name in ("tests", "benchmarks", "docs"))}
    assert listed == tree, (sorted(listed - tree), sorted(tree - listed))
    assert set(PACKAGES) <= listed


def test_architecture_equation_table_names_functions_that_exist():
    """Each function docs/architecture.md names for a paper equation exists: a dotted name
    resolves, and a bare name is an attribute of a module (or class) named in the same row."""
    import importlib
    import re

    text = (ROOT / "docs" / "architecture.md").read_text()
    table = text.split("## Paper equations", 1)[1]
    rows = [line for line in table.splitlines() if line.startswith("| ") and "---" not in line]
    assert len(rows) > 20
    checked = 0
    for row in rows[1:]:
        tokens = re.findall(r"`([A-Za-z_][\w.]*)`", row)
        modules = []
        for tok in tokens:
            if "." not in tok or tok.split(".")[0] not in PACKAGES:
                continue
            try:
                mod, attr = importlib.import_module(tok), None
            except ImportError:
                path, attr = tok.rsplit(".", 1)
                mod = importlib.import_module(path)
                assert hasattr(mod, attr), f"{tok} (row {row[:40]!r})"
            modules.append(mod)
            if attr is not None:
                modules.append(getattr(mod, attr))  # a class: its methods may be named bare
            checked += 1
        for tok in tokens:
            if "." in tok or not tok.isidentifier():
                continue
            assert any(hasattr(m, tok) for m in modules), f"{tok} in row {row[:40]!r}"
            checked += 1
    assert checked > 60


def import_graph(root=ROOT, packages=PACKAGES):
    """``{module: {project module it imports}}``, every import statement counted; ``from
    pkg import sub`` names the submodule ``pkg.sub`` only (not ``pkg``'s ``__init__``)."""
    graph = {}
    for pkg in packages:
        for path in sorted((root / pkg).rglob("*.py")):
            me = module_name(path, root)
            names = [n for n in imported_modules(path, me)
                     if n.split(".")[0] in packages and _is_module(n, root) and n != me]
            graph[me] = {n for n in names if not any(o.startswith(n + ".") for o in names)}
    return graph


def import_cycles(graph):
    """The strongly connected components of ``graph`` with more than one module (sorted)."""
    index, low, stack, on, found = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                found.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return sorted(found)


def test_no_module_imports_itself_round_a_cycle():
    """Modules import one another one way: no cycle through any import statement."""
    assert import_cycles(import_graph()) == []
    # the check sees a cycle when there is one
    assert import_cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


#: The most lines of one module of the packages (split by responsibility above it).
MAX_MODULE_LINES = 900


def test_no_module_is_over_900_lines():
    long = {module_name(p): n for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py")
            if (n := len(p.read_text().splitlines())) > MAX_MODULE_LINES}
    assert long == {}


#: The line that gives one reason for every import inside a function of a module.
LAZY_MARK = "# Imports inside functions: "


def local_imports_without_reason(path):
    """Line numbers of the imports inside a function of ``path`` whose first line carries no
    comment giving the reason (a lazy import must say why: the command line's fast start,
    an optional dependency, a worker's memory...). A module whose lazy imports share one
    reason says it once, on a line of its own: ``# Imports inside functions: <reason>``."""
    text = path.read_text()
    lines = text.splitlines()
    if any(line.startswith(LAZY_MARK) for line in lines):
        return []
    tree = ast.parse(text, filename=str(path))
    bad = []
    for fn in ast.walk(tree):
        if not isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
            continue
        for node in ast.walk(fn):
            if isinstance(node, (ast.Import, ast.ImportFrom)):
                first = lines[node.lineno - 1]
                above = lines[node.lineno - 2].strip() if node.lineno > 1 else ""
                if "#" not in first and not above.startswith("#"):
                    bad.append(node.lineno)
    return sorted(set(bad))


def test_imports_are_at_the_top_or_say_why():
    found = {module_name(p): bad for pkg in PACKAGES for p in sorted((ROOT / pkg).rglob("*.py"))
             if (bad := local_imports_without_reason(p))}
    assert found == {}


def test_the_import_check_sees_an_unexplained_local_import(tmp_path):
    f = tmp_path / "m.py"
    f.write_text("import os\n\n\ndef f():\n    import json\n\n    import csv  # here: why\n"
                 "    # here: why\n    import io\n    return json, csv, io, os\n")
    assert local_imports_without_reason(f) == [5]
    f.write_text(f"{LAZY_MARK}the fast start\n" + f.read_text())
    assert local_imports_without_reason(f) == []
