"""A campaign folder: its layout, manifest and identity, the outputs it keeps, the checks of
its files.

The names of the folder's files (:mod:`validation.campaign` describes the layout), the errors a
campaign raises, the disk-space check, the atomic writers, the manifest (written with the
scenario and nominal before any run, :func:`_write_setup`), the campaign's identity and the
refusal of a folder that holds another campaign (:func:`_prepare_dir`), the output groups and
rows a campaign keeps (``--outputs``, ``--output-step``), the check of the setup files and of a
stored run's files against the sha256 their manifest or record holds (:func:`load_setup_files`,
:func:`verify_run`). Importing it loads neither numpy, pyarrow nor the simulator (the command
line checks a campaign's options and disk before they load): those are imported where used.
"""

import difflib
import hashlib
import importlib.metadata as md
import json
import math
import os
import platform
import shutil
import tomllib

from lunarnav import io as _io
from lunarnav.errors import EnvironmentFault, InputError
from lunarnav.io import atomic_write_bytes
from lunarnav.provenance import code_hash, nominal_provenance

MANIFEST = "manifest.json"
SCENARIO_FILE = "scenario.toml"
NOMINAL_FILE = "nominal.npz"
#: The nominal of campaign folders written before :data:`FORMAT_VERSION` 2: a pickle,
#: never read (a folder holding one is refused, :func:`_prepare_dir`).
LEGACY_NOMINAL_FILE = "nominal.pkl"
#: Version of the folder's layout (``manifest.json["format_version"]``); 2: the nominal
#: is plain data and the manifest records the sha256 of the scenario and the nominal.
FORMAT_VERSION = 2
#: The setup files of a campaign, verified against ``manifest.json["files"]`` before use.
SETUP_FILES = (SCENARIO_FILE, NOMINAL_FILE)
RUNS_DIR = "runs"
RESULTS = "results"
RESIDUALS = "residuals"
#: Output groups that ``--outputs`` may add and ``all`` does not hold (off by default):
#: ``residuals``, each update's innovation, onboard innovation covariance and NIS.
OPTIONAL_GROUPS = (RESIDUALS,)
SUMMARY = "summary.json"
#: one row per run: its deorbit draws (:mod:`validation.dispersions`), beside ``results``
DISPERSIONS = "dispersions.parquet"
#: Parquet writer options of the run files, chosen by measurement on full high runs (1881
#: rows x 82 columns, 1.23 MB of float64): snappy 1.45 MB per run (32 ms to write), zstd
#: level 3 with byte-stream-split floats 0.96 MB (5.5 ms); higher zstd levels gain < 1 %
#: for 3-4x the write time. One row group per run file.
PARQUET_OPTIONS = dict(compression="zstd", compression_level=3, use_dictionary=False,
                       use_byte_stream_split=True)
#: Keys of the manifest that identify a campaign (a resumed campaign must match them):
#: runs of other code (``code_hash``, :func:`lunarnav.provenance.code_hash`) are never mixed in.
#: ``outputs`` (the kept output groups, None for all) and ``output_step`` (s between kept
#: rows, None for every output time) are part of it: a campaign's files all hold the same
#: columns and rows.
IDENTITY_KEYS = ("scenario_hash", "root_seed", "t_end", "code_hash", "outputs", "output_step")


class CampaignError(InputError):
    """A campaign cannot start (its message names the option to change)."""


class DiskSpaceError(EnvironmentFault):
    """The campaign's runs cannot fit in the free space of ``--out`` (both named)."""


#: Bytes a run file and its record take at least besides the rows (the JSON record with
#: its checkpoint values and deorbit draws, the Parquet footer and metadata, its row in
#: the dispersions file; measured 6-9 kB).
RUN_OVERHEAD_BYTES = 6000
#: Stored bytes per float64 value of a run file: zstd with byte-stream-split floats keeps
#: 0.96 MB of the 1.23 MB of a full high run (0.78); 0.85 leaves a margin.
STORED_BYTES_PER_VALUE = 0.85 * 8


def _free_bytes(path):
    """Free bytes of the file system holding ``path`` (its nearest existing ancestor)."""
    path = os.path.abspath(path)
    while not os.path.exists(path):
        path = os.path.dirname(path)
    return shutil.disk_usage(path).free


def _size(n):
    for unit, scale in (("TB", 1e12), ("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if n >= scale:
            return f"{n / scale:.3g} {unit}"
    return f"{n:.0f} B"


def check_disk(out_dir, runs, bytes_per_run):
    """Refuse (:class:`DiskSpaceError`, naming both) a campaign whose ``runs`` runs of
    ``bytes_per_run`` each do not fit in the free space of ``out_dir``."""
    need = int(runs) * float(bytes_per_run)
    free = _free_bytes(out_dir)
    if need > free:
        raise DiskSpaceError(
            f"--out {out_dir}: the campaign needs about {_size(need)} ({runs} runs x "
            f"{_size(bytes_per_run)}) and its file system has {_size(free)} free; free space, "
            "keep fewer outputs (--outputs, --output-step), fly fewer runs or use another --out")


def bytes_per_run(rows, columns):
    """Disk a run file and its record take: ``rows`` x ``columns`` float64 values."""
    return RUN_OVERHEAD_BYTES + rows * columns * STORED_BYTES_PER_VALUE


# ---------------------------------------------------------------- atomic files
def atomic_write_json(path, obj):
    """Atomic JSON file (sorted keys, indented)."""
    _io.atomic_write_json(path, obj, sort_keys=True)


def _sha256(path):
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _write_parquet_atomic(table, path):
    """Write a pyarrow table atomically (:data:`PARQUET_OPTIONS`); return the sha256 of
    the file written."""
    import pyarrow.parquet as pq  # here: mc checks the disk first

    with _io.atomic_file(path) as tmp:
        pq.write_table(table, tmp, **PARQUET_OPTIONS)
        digest = _sha256(tmp)
    return digest


# ---------------------------------------------------------------- versions, manifest
def package_versions():
    """Versions of Python and the numerical packages (for the manifest)."""
    out = {"python": platform.python_version()}
    for name in ("lunarnav", "numpy", "scipy", "numba", "pandas", "pyarrow", "tqdm"):
        try:
            out[name] = md.version(name)
        except md.PackageNotFoundError:
            out[name] = None
    return out


def read_manifest(out_dir):
    """The manifest of a campaign directory, or None; a manifest that is not a JSON
    object raises :class:`CampaignError` naming it and what to do."""
    path = os.path.join(out_dir, MANIFEST)
    if not os.path.exists(path):
        return None
    return _io.read_json_object(path, CampaignError, "campaign")


def verified_bytes(path, expected):
    """The bytes of ``path`` if their sha256 is ``expected``, else :class:`CampaignError`
    naming the file (the check comes before any parsing)."""
    try:
        with open(path, "rb") as fh:
            data = fh.read()
    except FileNotFoundError:
        raise CampaignError(f"{path} is missing: restore it, or use --force to fly the "
                            "campaign again") from None
    got = hashlib.sha256(data).hexdigest()
    if not isinstance(expected, str) or got != expected:
        raise CampaignError(f"{path} refused: its sha256 {got[:16]}... is not the one the "
                            f"campaign's manifest records ({str(expected)[:16]}...); it is not "
                            "this campaign's file: restore it, or use --force to fly the "
                            "campaign again")
    return data


def run_paths(out_dir, index):
    """(Parquet path, JSON record path) of run ``index``."""
    name = f"run_{int(index):06d}"
    return (os.path.join(out_dir, RESULTS, name + ".parquet"),
            os.path.join(out_dir, RUNS_DIR, name + ".json"))


def residual_path(out_dir, index):
    """The residual file of run ``index`` (output group ``residuals``)."""
    return os.path.join(out_dir, RESIDUALS, f"run_{int(index):06d}.parquet")


# ---------------------------------------------------------------- kept outputs
def check_outputs(outputs=None, output_step=None, output_interval=None):
    """The normalized output selection ``(groups, step)`` of ``--outputs`` / ``--output-step``.

    ``outputs``: None (every column) or group names of
    :data:`truth_sim.simulator.OUTPUT_GROUPS` (a comma-separated string or a sequence;
    ``all`` means every group) and of the optional groups :data:`OPTIONAL_GROUPS`, which
    ``all`` does not include; returned as a tuple in the groups' order (the optional ones
    last), or None when every group of the table and no optional one is kept. ``output_step``: None (every output time) or seconds between kept
    rows, > 0 and, when ``output_interval`` (the scenario's ``simulation.output_interval_s``)
    is given, an integer multiple of it; returned as a float, or None when it equals the
    interval. Raises :class:`CampaignError` naming the option and the problem.
    """
    from truth_sim.simulator import OUTPUT_GROUPS  # here: mc checks the disk first

    groups = None
    if outputs is not None:
        names = ([x.strip() for x in outputs.split(",")] if isinstance(outputs, str)
                 else [str(x).strip() for x in outputs])
        names = [x for x in names if x]
        known = f"{', '.join(OUTPUT_GROUPS)}, or all; and the optional {OPTIONAL_GROUPS[0]}"
        if not [x for x in names if x not in OPTIONAL_GROUPS]:
            raise CampaignError("--outputs: give at least one output group, e.g. "
                                f"--outputs nav_error,dispersion (known: {known})")
        bad = [x for x in names if x != "all" and x not in OUTPUT_GROUPS
               and x not in OPTIONAL_GROUPS]
        if bad:
            near = [m for x in bad for m in difflib.get_close_matches(
                x, [*OUTPUT_GROUPS, *OPTIONAL_GROUPS], n=1)]
            hint = f" (did you mean {', '.join(near)}?)" if near else ""
            raise CampaignError(f"--outputs: unknown output group(s) {', '.join(bad)}{hint}; "
                                f"known: {known}")
        table = tuple(OUTPUT_GROUPS) if "all" in names else tuple(g for g in OUTPUT_GROUPS
                                                                  if g in names)
        groups = table + tuple(g for g in OPTIONAL_GROUPS if g in names)
        if groups == tuple(OUTPUT_GROUPS):
            groups = None
    step = None
    if output_step is not None:
        try:
            step = float(output_step)
        except (TypeError, ValueError):
            raise CampaignError(f"--output-step: expected seconds, got {output_step!r}") from None
        if not (math.isfinite(step) and step > 0.0):
            raise CampaignError(f"--output-step must be a finite number of seconds > 0, got "
                                f"{output_step!r}")
        if output_interval is not None:
            k = step / float(output_interval)
            if abs(k - round(k)) > 1e-9 * max(1.0, k) or round(k) < 1:
                raise CampaignError(
                    f"--output-step {step:g} s must be an integer multiple of the scenario's "
                    f"output interval (simulation.output_interval_s = {output_interval:g} s)")
            if round(k) == 1:
                step = None
    return groups, step


def kept_columns(groups):
    """The output columns a campaign keeping ``groups`` (None: all) stores, ``t`` first,
    in :data:`truth_sim.simulator.OUTPUT_COLUMNS` order."""
    from truth_sim.simulator import OUTPUT_COLUMNS, OUTPUT_GROUPS  # here: mc checks the disk first

    if groups is None:
        return list(OUTPUT_COLUMNS)
    keep = {"t"}.union(*(OUTPUT_GROUPS[g] for g in groups if g in OUTPUT_GROUPS))
    return [c for c in OUTPUT_COLUMNS if c in keep]


def keeps_residuals(groups):
    """Whether a campaign keeping ``groups`` (:func:`check_outputs`) records the filter
    residuals (the optional output group ``residuals``)."""
    return groups is not None and RESIDUALS in groups


def kept_rows(output_ticks, dt, step):
    """Indices of the output rows kept at ``step`` s (None: all): the output times that are
    multiples of ``step``, and always the last (landing, or the end time)."""
    import numpy as np  # here: mc checks the disk first

    ticks = np.asarray(output_ticks, dtype=np.int64)
    if step is None:
        return np.arange(ticks.size)
    every = int(round(step / dt))
    keep = ticks % every == 0
    keep[-1] = True
    return np.nonzero(keep)[0]


# ---------------------------------------------------------------- setup files, stored runs
def load_setup_files(out_dir, files, scenario_hash=None):
    """``(scenario, nominal)`` of a campaign folder, each file checked against its sha256
    in ``files`` (``manifest.json["files"]``) before it is parsed, and the scenario
    against ``scenario_hash``; raises :class:`CampaignError` naming the refused file."""
    from lunarnav.scenario import load_scenario  # here: mc checks the disk first
    from trajectory.nominal import NominalTrajectory  # here: mc checks the disk first

    sc_path = os.path.join(out_dir, SCENARIO_FILE)
    nom_path = os.path.join(out_dir, NOMINAL_FILE)
    files = files or {}
    verified_bytes(sc_path, files.get(SCENARIO_FILE))
    nom_bytes = verified_bytes(nom_path, files.get(NOMINAL_FILE))
    try:
        scenario = load_scenario(sc_path)
    except (InputError, tomllib.TOMLDecodeError) as exc:
        raise CampaignError(f"{sc_path} refused: {exc}") from None
    if scenario_hash is not None and scenario.content_hash != scenario_hash:
        raise CampaignError(f"{sc_path} does not match the manifest's scenario hash")
    try:
        nominal = NominalTrajectory.from_npz(nom_bytes, name=nom_path)
    except ValueError as exc:
        raise CampaignError(f"{nom_path} refused: {exc}") from None
    return scenario, nominal


def verify_run(out_dir, index, expected_rows, rejected=None):
    """The JSON record of a finished, intact run ``index``; None if it must be (re)run.

    A run whose files exist but do not hold up (record unreadable or of another run, row
    count, Parquet file missing, changed or unreadable) is rejected: when ``rejected`` is
    a list, ``{"index", "reason"}`` is appended to it. A run never started is not.
    """
    pq_path, js_path = run_paths(out_dir, index)
    name = os.path.basename(pq_path)

    def reject(reason):
        if rejected is not None:
            rejected.append({"index": int(index), "reason": reason})
        return None

    if not os.path.exists(js_path):
        return None
    try:
        with open(js_path) as fh:
            rec = json.load(fh)
    except (OSError, ValueError) as exc:
        return reject(f"record {os.path.basename(js_path)} unreadable ({exc})")
    if not isinstance(rec, dict) or rec.get("index") != int(index) or "status" not in rec:
        return reject(f"record {os.path.basename(js_path)} does not describe run {index}")
    if rec["status"] != 0:
        return rec
    if rec.get("rows") != expected_rows:
        return reject(f"record says {rec.get('rows')} rows, the campaign {expected_rows}")
    if not isinstance(rec.get("checkpoints"), dict):
        return reject(f"record {os.path.basename(js_path)} holds no checkpoint values")
    if not os.path.exists(pq_path):
        return reject(f"{name} missing")
    try:
        if _sha256(pq_path) != rec.get("sha256"):
            return reject(f"{name}: sha256 differs from its record (size "
                          f"{os.path.getsize(pq_path)} bytes)")
        import pyarrow.parquet as pq  # here: mc checks the disk first

        rows = pq.read_metadata(pq_path).num_rows
    except Exception as exc:  # unreadable file: run again
        return reject(f"{name} unreadable ({type(exc).__name__}: {exc})")
    if rows != expected_rows:
        return reject(f"{name} holds {rows} rows, expected {expected_rows}")
    if "residuals_sha256" in rec:
        path = residual_path(out_dir, index)
        if not os.path.exists(path):
            return reject(f"residual file of {name} missing")
        if _sha256(path) != rec["residuals_sha256"]:
            return reject(f"residual file of {name}: sha256 differs from its record")
    return rec


# ---------------------------------------------------------------- identity, setup
def _identity(scenario, root_seed, t_end, outputs=None, output_step=None):
    return {"scenario_hash": scenario.content_hash, "root_seed": int(root_seed),
            "t_end": None if t_end is None else float(t_end), "code_hash": code_hash(),
            "outputs": None if outputs is None else list(outputs), "output_step": output_step}


def _prepare_dir(out_dir, identity, force):
    try:
        man = read_manifest(out_dir)
    except CampaignError:
        if not force:
            raise
        _wipe(out_dir)
        return
    if man is not None and man.get("format_version") != FORMAT_VERSION:
        if not force:
            old = os.path.exists(os.path.join(out_dir, LEGACY_NOMINAL_FILE))
            raise CampaignError(
                f"--out {out_dir} holds a campaign folder of format version "
                f"{man.get('format_version', 1)}"
                + (f" (its nominal, {LEGACY_NOMINAL_FILE}, is a pickle, which lunarnav no "
                   "longer reads)" if old else "")
                + f"; this lunarnav reads version {FORMAT_VERSION}: use --force to fly the "
                "campaign again into it, or another --out")
        _wipe(out_dir)
        return
    if man is not None:
        same = all(man.get(k) == identity[k] for k in IDENTITY_KEYS)
        if not same:
            if not force and all(man.get(k) == identity[k] for k in IDENTITY_KEYS
                                 if k != "code_hash"):
                there = man.get("code_hash") or "unknown (written before code identities)"
                raise CampaignError(
                    f"--out {out_dir} holds runs made by other code (code identity {there[:12]} "
                    f"there, {identity['code_hash'][:12]} here): results of different code are "
                    "not mixed; use another --out, or --force to discard those runs and fly "
                    "the campaign again")
            if not force:
                diff = ", ".join(f"{k}: {man.get(k)!r} there, {identity[k]!r} here"
                                 for k in IDENTITY_KEYS if man.get(k) != identity[k])
                raise CampaignError(f"--out {out_dir} holds a campaign of another scenario, seed "
                                    f"or kept outputs ({diff}); use another --out or --force "
                                    "to replace it")
            _wipe(out_dir)
    elif os.path.isdir(out_dir) and os.listdir(out_dir):
        if not force:
            raise CampaignError(f"--out {out_dir} is not empty and holds no campaign manifest; "
                                "use another --out or --force to write into it")
        _wipe(out_dir)


def _wipe(out_dir):
    for name in (RUNS_DIR, RESULTS):
        shutil.rmtree(os.path.join(out_dir, name), ignore_errors=True)
    for name in (SUMMARY, DISPERSIONS, MANIFEST, SCENARIO_FILE, NOMINAL_FILE,
                 LEGACY_NOMINAL_FILE):
        p = os.path.join(out_dir, name)
        if os.path.exists(p):
            os.unlink(p)


def _record_status(out_dir, index):
    """The status in run ``index``'s record, or None when it cannot be read."""
    try:
        with open(run_paths(out_dir, index)[1]) as fh:
            status = json.load(fh).get("status")
    except (OSError, ValueError, AttributeError):
        return None
    return status if isinstance(status, int) else None


def _write_setup(out_dir, scenario, identity, t_end):
    """``(rows per run, {setup file: sha256})``; on a new campaign, first write its
    scenario, nominal and manifest (last). A stored campaign's setup files are checked
    against the manifest's sha256 and read back before any run is flown."""
    nom_path = os.path.join(out_dir, NOMINAL_FILE)
    man = read_manifest(out_dir)
    if man is not None and os.path.exists(nom_path) and os.path.exists(
            os.path.join(out_dir, SCENARIO_FILE)):
        files = man.get("files")
        rows = man.get("rows_per_run")
        if not isinstance(files, dict) or not isinstance(rows, int):
            raise CampaignError(f"{os.path.join(out_dir, MANIFEST)} is damaged (no files or "
                                "rows_per_run): restore it, or use --force to fly the campaign "
                                "again")
        load_setup_files(out_dir, files, identity["scenario_hash"])
        return rows, files

    from trajectory.design import build_nominal  # here: mc checks the disk first
    from truth_sim.simulator import prepare  # here: mc checks the disk first

    nominal = build_nominal(scenario)
    try:
        setup = prepare(scenario, t_end=t_end, nominal=nominal)
    except ValueError as exc:
        raise CampaignError(f"--t-end: {exc}") from None
    expected_rows = int(kept_rows(setup.output_ticks, setup.geo.dt,
                                  identity["output_step"]).size)
    sc_bytes = scenario.to_toml().encode()
    nom_bytes = nominal.to_npz_bytes()
    atomic_write_bytes(os.path.join(out_dir, SCENARIO_FILE), sc_bytes)
    atomic_write_bytes(nom_path, nom_bytes)
    files = {SCENARIO_FILE: hashlib.sha256(sc_bytes).hexdigest(),
             NOMINAL_FILE: hashlib.sha256(nom_bytes).hexdigest()}
    man = dict(identity)
    man.update({"format_version": FORMAT_VERSION, "files": files,"scenario_name": scenario.name,
                "scenario_description": scenario.description,
                "nominal": nominal_provenance(scenario),
                "rows_per_run": expected_rows,
                "columns": ["run", *kept_columns(identity["outputs"])],
                "versions": package_versions(),
                "seeding": "run k, error source s: numpy.random.SeedSequence(root_seed, "
                           "spawn_key=(k, lunarnav.sources.stream_key(s))), PCG64",
                "layout": "one row per run and output time"})
    atomic_write_json(os.path.join(out_dir, MANIFEST), man)
    return expected_rows, files


def recorded_runs(out_dir):
    """The sorted indices of the runs with a record file in the folder ``out_dir``."""
    try:
        names = os.listdir(os.path.join(out_dir, RUNS_DIR))
    except FileNotFoundError:
        names = []
    return sorted(int(n[4:-5]) for n in names
                  if n.startswith("run_") and n.endswith(".json") and n[4:-5].isdigit())
