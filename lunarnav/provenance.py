"""The project's code identity, and numba's compiled-kernel cache keyed by it.

:func:`code_hash` is the one answer to "which code made this number": the sha256 of the
source of every module of the project's packages (``lunarnav``, ``truth_sim``,
``flight_sw``, ``trajectory``, ``lincov``, ``validation``, ``lunarnav_cli``) and of the
files shipped with them (scenario files and other ``.toml`` data), taken over sorted relative paths. It is computed once
per process (a few milliseconds) and used by every consumer that names a result: campaign
manifests and their resume check, the Dask workers' source check and report provenance.

numba keys its own on-disk cache on the file that *defines* a jitted function; a kernel
whose callee lives in another file (the simulator calling the gravity model) would load
stale machine code after the callee is edited. Each kernel is therefore keyed by
:func:`module_key` of its module: the hash of the sources of that module and of every
project module it imports, transitively (:func:`reachable_modules`, read from the import
statements without importing anything). An edit of a module reaches exactly the kernels
whose modules can reach it: editing ``lunarnav/models/gravity.py`` recompiles the
simulator, the flight software and LinCov, but not the rotations or covariance kernels;
editing the command line, the reports, the statistics or a scenario file recompiles
nothing. Going back to earlier sources finds their compiled kernels again.
:func:`configure_numba_cache` installs the cache locator that does this
(:mod:`lunarnav.kernel_cache`) under ``<root>``, which is ``$LUNARNAV_NUMBA_CACHE_DIR`` or
else ``$XDG_CACHE_HOME/lunarnav/numba`` (default ``~/.cache/lunarnav/numba``). It runs when
``lunarnav`` is imported, which every other package of the project does first, so it
precedes numba's first compilation on every path into the code (command line, ``import``
from Python or a notebook, campaign workers, Dask workers, pytest).

This module imports only the standard library (the command line's parser must stay
free of the numerical packages).
"""

import ast
import hashlib
import importlib.util
import os
import re
import shutil
import sys
import tempfile
import textwrap
import time
import warnings

#: The packages whose sources make a result.
PACKAGES = ("lunarnav", "truth_sim", "flight_sw", "trajectory", "lincov", "validation",
            "lunarnav_cli")
#: File endings that belong to the code identity (modules and shipped data files).
SUFFIXES = (".py", ".toml")
#: Environment variable naming the root of the compiled-kernel cache.
CACHE_ENV = "LUNARNAV_NUMBA_CACHE_DIR"
#: How many keys' compiled kernels each module keeps (the current one included).
KEEP_IDENTITIES = 4
#: A directory used more recently than this (s) is never pruned: a process of other code
#: may still be running from it.
PRUNE_GRACE_S = 3600.0
#: Marker file touched in an identity's directory each time a process uses it.
USED_MARKER = ".last_used"
#: Length of the hash prefix naming a cache directory.
DIR_HASH_CHARS = 16

_CODE_HASH = None
_CONFIGURED = None


def package_roots():
    """``{package: directory}`` of the project's packages, found without importing them."""
    here = os.path.dirname(os.path.abspath(__file__))
    parent = os.path.dirname(here)
    roots = {}
    for pkg in PACKAGES:
        path = os.path.join(parent, pkg)
        if not os.path.isfile(os.path.join(path, "__init__.py")):
            spec = importlib.util.find_spec(pkg)
            locs = list(spec.submodule_search_locations or []) if spec is not None else []
            if not locs:
                raise ImportError(f"lunarnav: package {pkg!r} of the project is not installed")
            path = locs[0]
        roots[pkg] = path
    return roots


def source_files(roots=None):
    """Sorted ``(relative name, absolute path)`` of every file in the code identity."""
    roots = package_roots() if roots is None else roots
    out = []
    for pkg, root in roots.items():
        for folder, dirs, names in os.walk(root):
            dirs[:] = [d for d in dirs if d != "__pycache__" and not d.startswith(".")]
            for name in names:
                if name.endswith(SUFFIXES):
                    path = os.path.join(folder, name)
                    rel = os.path.relpath(path, root).replace(os.sep, "/")
                    out.append((f"{pkg}/{rel}", path))
    out.sort()
    return out


def hash_sources(roots=None):
    """sha256 (hex) over the sorted relative names and bytes of :func:`source_files`."""
    h = hashlib.sha256()
    for rel, path in source_files(roots):
        with open(path, "rb") as fh:
            data = fh.read()
        h.update(f"{rel}\0{len(data)}\0".encode())
        h.update(data)
    return h.hexdigest()


def code_hash():
    """The code identity of this process (sha256 hex of the project's sources and data).

    Computed once per process: modules already imported cannot change under it, so a
    later edit of a file is a new identity only for a new process.
    """
    global _CODE_HASH
    if _CODE_HASH is None:
        _CODE_HASH = hash_sources()
    return _CODE_HASH


def module_files(roots=None):
    """``{module name: absolute path}`` of every module of the project's packages
    (``lunarnav/models/gravity.py`` is ``lunarnav.models.gravity``, a package's
    ``__init__.py`` is the package)."""
    out = {}
    for rel, path in source_files(roots):
        if not rel.endswith(".py"):
            continue
        name = rel[:-3].replace("/", ".")
        if name.endswith(".__init__"):
            name = name[:-len(".__init__")]
        out[name] = path
    return out


def _with_parents(name):
    """``a.b.c`` and the packages that importing it executes first (``a``, ``a.b``)."""
    parts = name.split(".")
    return [".".join(parts[:k]) for k in range(1, len(parts) + 1)]


#: The start of an import statement on its own line (at any indentation).
_IMPORT_START = re.compile(r"^[ \t]*(?:from[ \t]+[\w.]+[ \t]+import\b|import[ \t]+[\w.])", re.M)
#: A module imported by name (``importlib.import_module("a.b")``, ``__import__("a.b")``).
_IMPORT_CALL = re.compile(r"""(?:import_module|__import__)\(\s*["']([\w.]+)["']""")
#: The line of a package ``__init__`` that imports every module in its folder by discovery
#: (:mod:`lunarnav.sensors`): the package reaches each of them.
DISCOVERY_MARK = "# lunarnav: this package imports every module in its folder"


def import_statements(text):
    """The import statements of a module's source, each parsed (:mod:`ast`) on its own.

    Only the lines that start an import are read (with their parenthesized or
    backslash-continued rest), which is some fifty times faster than parsing whole
    modules; a line of prose that happens to parse as an import (in a docstring) only
    adds a module to the set, never removes one, and an import that is not at the start
    of a line (``if x: import y``) is not written in the project (a test compares this
    with the full parse of every module). A module imported by a constant name
    (``importlib.import_module("a.b")``) counts as ``import a.b``."""
    out = []
    for m in _IMPORT_START.finditer(text):
        start = m.start()
        end = text.find("\n", start)
        end = len(text) if end < 0 else end
        line = text[start:end]
        if "(" in line and ")" not in line:
            close = text.find(")", end)
            end = len(text) if close < 0 else close + 1
        else:
            while line.rstrip().endswith("\\") and end < len(text):
                nxt = text.find("\n", end + 1)
                end = len(text) if nxt < 0 else nxt
                line = text[start:end]
        try:
            out.extend(ast.parse(textwrap.dedent(text[start:end]).strip()).body)
        except SyntaxError:  # prose in a docstring
            continue
    out.extend(ast.Import(names=[ast.alias(name=m.group(1))]) for m in _IMPORT_CALL.finditer(text))
    return out


def imported_modules(name, path, modules, statements=None):
    """The project modules that module ``name`` (source at ``path``) imports anywhere in its
    source (top level or inside functions), with the packages their import executes:
    ``import a.b`` and ``from a.b import c`` reach ``a``, ``a.b`` and, when ``c`` is a module,
    ``a.b.c``. Only names in ``modules`` (the project's) are kept. ``statements`` (default:
    :func:`import_statements` of the file) are the parsed statements to read. A package
    whose ``__init__`` holds :data:`DISCOVERY_MARK` imports each module of its folder."""
    is_init = os.path.basename(path) == "__init__.py"
    text = None
    if statements is None or is_init:
        with open(path, encoding="utf-8") as fh:
            text = fh.read()
    if statements is None:
        statements = import_statements(text)
    package = name if is_init else name.rpartition(".")[0]
    found = set()
    for node in statements:
        if isinstance(node, ast.Import):
            for alias in node.names:
                found.update(_with_parents(alias.name))
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[:len(base) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module
            found.update(_with_parents(target))
            found.update(f"{target}.{alias.name}" for alias in node.names)
    if is_init and DISCOVERY_MARK in text:
        found.update(m for m in modules if m.rpartition(".")[0] == name)
    found.discard(name)
    return {m for m in found if m in modules}


def reachable_modules(name, modules=None, edges=None):
    """Module ``name``, the packages its import executes and every project module they
    import, transitively: all the project source that code of ``name`` can reach.
    ``edges`` (a dict, filled as modules are read) keeps each module's imports between
    calls."""
    modules = module_files() if modules is None else modules
    edges = {} if edges is None else edges
    if name not in modules:
        raise KeyError(f"{name!r} is not a module of the project")
    seen = set()
    todo = _with_parents(name)
    while todo:
        mod = todo.pop()
        if mod in seen or mod not in modules:
            continue
        seen.add(mod)
        if mod not in edges:
            edges[mod] = imported_modules(mod, modules[mod], modules)
        todo.extend(edges[mod] - seen)
    return seen


def hash_modules(names, modules):
    """sha256 (hex) over the sorted module names and the bytes of their sources."""
    h = hashlib.sha256()
    for mod in sorted(names):
        with open(modules[mod], "rb") as fh:
            data = fh.read()
        h.update(f"{mod}\0{len(data)}\0".encode())
        h.update(data)
    return h.hexdigest()


_MODULES = None
_BY_FILE = None
_EDGES = {}
_KERNEL_KEYS = {}


def _modules():
    global _MODULES, _BY_FILE
    if _MODULES is None:
        _MODULES = module_files()
        _BY_FILE = {os.path.realpath(path): name for name, path in _MODULES.items()}
    return _MODULES


def module_key(name):
    """The cache key of the compiled kernels defined in module ``name``: the hash of the
    sources of :func:`reachable_modules` (computed once per module and process).

    A kernel's machine code is made of its own module's functions and of what those
    resolve through the module's imports (callees, constants); its arguments come at run
    time. So an edit outside that set (the command line, the reports, the statistics, a
    scenario file) leaves the key, and the compiled kernels, as they were, while an edit of
    a module the kernel can reach (``lunarnav/models/gravity.py`` for the simulator) gives
    a new key. Results still carry the whole-tree :func:`code_hash`.
    """
    if name not in _KERNEL_KEYS:
        modules = _modules()
        _KERNEL_KEYS[name] = hash_modules(reachable_modules(name, modules, _EDGES), modules)
    return _KERNEL_KEYS[name]


def module_of_file(path):
    """The project module whose source is ``path``, or None."""
    _modules()
    return _BY_FILE.get(os.path.realpath(path))


def short_hash(value=None):
    """The first 12 characters of a code identity (for messages)."""
    return (code_hash() if value is None else value)[:12]


def cache_root():
    """Root folder of the compiled-kernel cache: ``$LUNARNAV_NUMBA_CACHE_DIR``, else
    ``$XDG_CACHE_HOME/lunarnav/numba`` (default ``~/.cache/lunarnav/numba``). It is
    independent of ``$LUNARNAV_CACHE_DIR``, the folder of flown nominal trajectories."""
    env = os.environ.get(CACHE_ENV)
    if env:
        return os.path.abspath(env)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "lunarnav", "numba")


#: Folder names of the cache's earlier layout (one folder per whole-tree identity).
OLD_LAYOUT = re.compile(r"[0-9a-f]{%d}" % DIR_HASH_CHARS)


def prune_cache(root, current, keep=KEEP_IDENTITIES, grace_s=PRUNE_GRACE_S, now=None,
                only=None):
    """Remove key directories under ``root`` beyond the ``keep`` most recently used
    (``current`` always stays; a directory used within ``grace_s`` seconds stays too;
    ``only``, a compiled pattern, limits the pruning to the names it matches in full).
    Returns the names removed."""
    now = time.time() if now is None else now
    try:
        names = os.listdir(root)
    except OSError:
        return []
    dirs = []
    for name in names:
        path = os.path.join(root, name)
        if name == current or not os.path.isdir(path) or (
                only is not None and not only.fullmatch(name)):
            continue
        marker = os.path.join(path, USED_MARKER)
        try:
            used = os.path.getmtime(marker if os.path.exists(marker) else path)
        except OSError:
            continue
        dirs.append((used, name, path))
    dirs.sort(reverse=True)
    removed = []
    for used, name, path in dirs[max(keep - 1, 0):]:
        if now - used < grace_s:
            continue
        shutil.rmtree(path, ignore_errors=True)
        removed.append(name)
    return removed


def mark_used(path):
    """Create ``path`` private to the user if needed and touch its :data:`USED_MARKER`.
    Raises PermissionError for a folder of another user or writable by others: numba's
    index files are pickles, so nobody else may write there."""
    from lunarnav.io import private_dir  # here: provenance loads before numba, numpy

    private_dir(path)
    st = os.stat(path)
    if hasattr(os, "getuid") and (st.st_uid != os.getuid() or st.st_mode & 0o022):
        raise PermissionError(f"{path} is owned by another user or writable by others")
    marker = os.path.join(path, USED_MARKER)
    with open(marker, "a"):
        pass
    os.utime(marker)


#: numba's own cache locators, tried after the project's (names in ``numba.core.caching``).
NUMBA_LOCATORS = ("UserProvidedCacheLocator", "InTreeCacheLocator", "UserWideCacheLocator",
                  "IPythonCacheLocator", "ZipCacheLocator")
#: The project's cache locator (:mod:`lunarnav.kernel_cache`).
PROJECT_LOCATOR = "lunarnav.kernel_cache.ProjectCacheLocator"


def kernel_cache_root():
    """The folder of the compiled kernels (:func:`configure_numba_cache`)."""
    return configure_numba_cache()


def _locator_setting(current):
    names = [n.strip() for n in (current or "").split(",") if n.strip()] or list(NUMBA_LOCATORS)
    return ",".join([PROJECT_LOCATOR] + [n for n in names if n != PROJECT_LOCATOR])


def configure_numba_cache():
    """Put the project's cache locator first among numba's (idempotent).

    Sets ``NUMBA_CACHE_LOCATOR_CLASSES`` (read by numba when it is imported, and inherited
    by worker processes) and, when numba is already imported, ``numba.config`` too: every
    kernel of the project is then cached under ``<root>/<module>/<key>``
    (:mod:`lunarnav.kernel_cache`, :func:`module_key`), never beside its sources, which
    numba keys on the defining file only. A root that cannot be written is reported (a
    warning naming ``$LUNARNAV_NUMBA_CACHE_DIR``) and replaced by a folder of the
    temporary directory. Returns the root. Imports nothing but the standard library.
    """
    global _CONFIGURED
    if _CONFIGURED is not None:
        return _CONFIGURED
    path = cache_root()
    try:
        os.makedirs(path, exist_ok=True)

        tempfile.TemporaryFile(dir=path).close()
    except OSError as exc:
        uid = os.getuid() if hasattr(os, "getuid") else "user"
        fallback = os.path.join(tempfile.gettempdir(), f"lunarnav-numba-{uid}")
        warnings.warn(f"lunarnav: cannot write the compiled-kernel cache {path} "
                      f"({exc.strerror or exc}); using {fallback} instead (set {CACHE_ENV} "
                      "to a writable folder)", RuntimeWarning, stacklevel=2)
        try:
            os.makedirs(fallback, exist_ok=True)
            tempfile.TemporaryFile(dir=fallback).close()
            path = fallback
        except OSError:
            path = tempfile.mkdtemp(prefix="lunarnav-numba-")
    setting = _locator_setting(os.environ.get("NUMBA_CACHE_LOCATOR_CLASSES"))
    os.environ["NUMBA_CACHE_LOCATOR_CLASSES"] = setting
    config = getattr(sys.modules.get("numba"), "config", None)
    if config is not None:
        config.CACHE_LOCATOR_CLASSES = setting
    _CONFIGURED = path
    return path


_NOTICE = {"stream": None}


def announce_compiles(stream=None):
    """Before this process's first kernel compilation, write one line to ``stream``
    (default ``sys.stderr``): the kernels are being compiled, and about how long that
    takes (:func:`lunarnav.kernel_cache.compile_estimate_s`). Used by the command line."""
    _NOTICE["stream"] = sys.stderr if stream is None else stream


def notice_stream():
    """Where :func:`announce_compiles` asked the compile notice to go (None: nowhere)."""
    return _NOTICE["stream"]


def nominal_provenance(scenario):
    """What flies the scenario's nominal: ``"built from [trajectory]"``, or the imported
    file and its sha256 (``"sha256:<hex> <path>"``), for reports and manifests."""
    if getattr(scenario, "nominal_file", None) is None:
        return "built from [trajectory]"
    return f"sha256:{scenario.nominal_sha256} {scenario.nominal_file}"
