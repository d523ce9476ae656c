"""Seeded, resumable Monte Carlo campaigns with tidy Parquet results.

Layout of a campaign directory ``DIR``::

    manifest.json        root seed, scenario content hash, t_end, code identity, versions,
                         the folder's format version and the sha256 of scenario.toml and
                         nominal.npz (written last of the three)
    scenario.toml        the effective scenario (sources applied), loaded by the workers
    nominal.npz          the nominal trajectory (plain arrays and JSON, no pickle), shared
                         by the workers
    results/run_000007.parquet   the rows of each successful run (tidy, float64; zstd):
                         the folder is the campaign's results, one dataset
                         (``pandas.read_parquet("DIR/results")``, :func:`load_results`)
    residuals/run_000007.parquet with the output group ``residuals`` only: the run's
                         filter residuals, one row per scheduled measurement
                         (:func:`residual_table`, :func:`residual_files`)
    runs/run_000007.json its record: status, error, seed, rows, sha256 of the Parquet
                         file (and of its residual file), the run's values at the
                         summary's checkpoints and its deorbit draws (``draws``: name with
                         unit -> value, SI)
    dispersions.parquet  one row per recorded run: ``run``, ``status`` and its deorbit
                         draws (:mod:`validation.dispersions`), to read beside
                         ``results`` (merge on ``run``)
    summary.json         counts, the failed runs (index, seed, error), the ensemble
                         statistics at PDI, end of braking and landing, the saturated runs,
                         the touchdown distribution and the sha256 of dispersions.parquet

Each row is stored once. Every Parquet file says what it holds without the rest of the
folder: its key-value metadata carry each column's unit (``lunarnav.units``) and the
campaign's identity with the run's seed (``lunarnav.campaign``), :func:`parquet_metadata`.

Nothing in the folder is code: no file is a pickle, and every file is checked against
the sha256 its manifest (scenario, nominal) or its run record (Parquet) holds before it
is parsed; a mismatch is refused naming the file. A folder of an older format (its
nominal a pickle) is refused, never read.

Every file is written to a temporary name in the same directory and renamed into
place, so a file that exists is complete; a run counts as done only when its JSON
record exists and (for a successful run) its Parquet file is readable, has the
expected row count and matches the recorded sha256. A campaign killed at any moment
and started again with the same command therefore recomputes only the missing or
damaged runs, and, each run being a pure function of (scenario, index, root seed),
the results are bit-identical to an uninterrupted campaign, whatever the number of
workers or the completion order.
"""

import hashlib
import json
import os
import shutil
import sys
import time

from lunarnav import io as _io
from lunarnav.errors import EnvironmentFault, InputError, environment_fault
from lunarnav.io import atomic_write_bytes  # re-exported for callers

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
    import pyarrow.parquet as pq

    with _io.atomic_file(path) as tmp:
        pq.write_table(table, tmp, **PARQUET_OPTIONS)
        digest = _sha256(tmp)
    return digest


# ---------------------------------------------------------------- versions, manifest
def package_versions():
    """Versions of Python and the numerical packages (for the manifest)."""
    import importlib.metadata as md
    import platform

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
    import math

    from truth_sim.simulator import OUTPUT_GROUPS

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
            import difflib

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
    from truth_sim.simulator import OUTPUT_COLUMNS, OUTPUT_GROUPS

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
    import numpy as np

    ticks = np.asarray(output_ticks, dtype=np.int64)
    if step is None:
        return np.arange(ticks.size)
    every = int(round(step / dt))
    keep = ticks % every == 0
    keep[-1] = True
    return np.nonzero(keep)[0]


# ---------------------------------------------------------------- one run (worker side)
#: The prepared setup of the campaign a worker flies: one entry at most, keyed by the
#: campaign's directory, scenario, end time and the code identity.
_SETUPS = {}


def load_setup_files(out_dir, files, scenario_hash=None):
    """``(scenario, nominal)`` of a campaign folder, each file checked against its sha256
    in ``files`` (``manifest.json["files"]``) before it is parsed, and the scenario
    against ``scenario_hash``; raises :class:`CampaignError` naming the refused file."""
    import tomllib

    from lunarnav.scenario import load_scenario
    from trajectory.nominal import NominalTrajectory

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


def _setup_for(out_dir, scenario_hash, t_end, files):
    from lunarnav.provenance import code_hash

    key = (os.path.abspath(out_dir), scenario_hash, t_end, code_hash(),
           tuple(sorted((files or {}).items())))
    setup = _SETUPS.get(key)
    if setup is None:
        from truth_sim.simulator import prepare

        scenario, nominal = load_setup_files(out_dir, files, scenario_hash)
        setup = prepare(scenario, t_end=t_end, nominal=nominal)
        _SETUPS.clear()
        _SETUPS[key] = setup
    return setup


def result_table(result, campaign=None, columns=None, rows=None):
    """pyarrow Table of a run's output rows: ``run`` (int64) then the output columns
    (float64): ``columns`` (names, default all of OUTPUT_COLUMNS, in that order) at the
    row indices ``rows`` (default all).

    The schema's key-value metadata hold the unit of every column (``lunarnav.units``,
    JSON) and, when ``campaign`` (a dict: the manifest's identity) is given, that dict with
    the run's index and seed (``lunarnav.campaign``, JSON).
    """
    import numpy as np
    import pyarrow as pa

    from truth_sim.simulator import OUTPUT_COLUMNS, OUTPUT_UNITS

    table = result.table if rows is None else result.table[rows]
    names = list(OUTPUT_COLUMNS) if columns is None else list(columns)
    col = {c: j for j, c in enumerate(OUTPUT_COLUMNS)}
    n = table.shape[0]
    cols = {"run": pa.array(np.full(n, result.index, dtype=np.int64))}
    for name in names:
        cols[name] = pa.array(np.ascontiguousarray(table[:, col[name]]))
    meta = {"lunarnav.units": json.dumps(dict(run="", **{c: OUTPUT_UNITS[c] for c in names}))}
    if campaign is not None:
        meta["lunarnav.campaign"] = json.dumps(dict(campaign, run=int(result.index)),
                                               sort_keys=True)
    return pa.table(cols).replace_schema_metadata(meta)


def residual_table(result, meas_tick, meas_sensor, dt, campaign=None):
    """pyarrow Table of a run's filter residuals: ``run``, ``meas`` (the update's index in
    the schedule), ``t`` (s), ``sensor`` (its code, :data:`flight_sw.schedule.SENSORS`),
    then :data:`truth_sim.simulator.RESIDUAL_COLUMNS`; one row per scheduled measurement
    up to the run's end (NaN where an update was skipped). The metadata say each sensor's
    name, rows and unit (``lunarnav.sensors``) and, with ``campaign``, the campaign's
    identity (``lunarnav.campaign``)."""
    import numpy as np
    import pyarrow as pa

    from flight_sw.schedule import MEAS_DIM, MEAS_UNIT, SENSORS
    from truth_sim.simulator import RESIDUAL_COLUMNS

    res = result.residuals
    n = res.shape[0]
    cols = {"run": pa.array(np.full(n, result.index, dtype=np.int64)),
            "meas": pa.array(np.arange(n, dtype=np.int64)),
            "t": pa.array(np.asarray(meas_tick[:n], dtype=float) * dt),
            "sensor": pa.array(np.asarray(meas_sensor[:n], dtype=np.int8))}
    for j, name in enumerate(RESIDUAL_COLUMNS):
        cols[name] = pa.array(np.ascontiguousarray(res[:, j]))
    meta = {"lunarnav.sensors": json.dumps(
        {str(k): {"name": s, "rows": MEAS_DIM[k], "unit": MEAS_UNIT[k]}
         for k, s in enumerate(SENSORS)})}
    if campaign is not None:
        meta["lunarnav.campaign"] = json.dumps(dict(campaign, run=int(result.index)),
                                               sort_keys=True)
    return pa.table(cols).replace_schema_metadata(meta)


def residual_files(out_dir):
    """``[(run index, path, sha256)]`` of the residual files of the campaign's successful
    runs, in index order, the sha256 from each run's record (:func:`read_residuals`
    checks it before parsing)."""
    return [(int(r["index"]), residual_path(out_dir, r["index"]), r["residuals_sha256"])
            for r in stored_records(out_dir)
            if r["status"] == 0 and "residuals_sha256" in r]


def read_residuals(path, sha256):
    """The residual table (pyarrow) of one run, refused unless its bytes match ``sha256``."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    return pq.read_table(pa.BufferReader(verified_bytes(path, sha256)))


def parquet_metadata(path):
    """``(units, campaign)`` of a run file, from its Parquet metadata alone: ``{column:
    unit}`` and the campaign's identity (root seed, scenario hash, code identity, t_end),
    the run index and its seed."""
    import pyarrow.parquet as pq

    meta = pq.read_schema(path).metadata or {}
    units = json.loads(meta.get(b"lunarnav.units", b"{}"))
    campaign = json.loads(meta.get(b"lunarnav.campaign", b"{}"))
    return units, campaign


def checkpoint_values(table, events):
    """A run's values at the summary's checkpoints: ``{checkpoint: {"t": s, "values":
    {column: value}}}`` for :data:`ENSEMBLE_COLUMNS` and the filter sigmas, at the output
    time nearest each of :data:`CHECKPOINTS` inside the run (else at its last time).

    ``table``: the run's (rows, OUTPUT_COLUMNS) array; ``events``: nominal event times, s.
    """
    import numpy as np

    from truth_sim.simulator import OUTPUT_COLUMNS

    col = {c: j for j, c in enumerate(OUTPUT_COLUMNS)}
    t_all = table[:, col["t"]]
    points = {}
    for name in CHECKPOINTS:
        t_ev = float(events[name])
        if t_ev <= t_all[-1] + 1e-9:
            points[name] = int(np.argmin(np.abs(t_all - t_ev)))
    if not points:
        points["end"] = t_all.size - 1
    names = list(ENSEMBLE_COLUMNS) + sorted(set(_SIGMA_OF.values()))
    return {name: {"t": float(t_all[i]), "values": {c: float(table[i, col[c]]) for c in names}}
            for name, i in points.items()}


def _touchdown_record(values, t_landing):
    """A run record's ``touchdown``: None without one, else ``{column: value}`` of
    :data:`truth_sim.simulator.TOUCHDOWN_COLUMNS` and the nominal's landing time."""
    import math

    from truth_sim.simulator import TOUCHDOWN_COLUMNS

    if not math.isfinite(float(values[0])):
        return None
    out = {c: float(v) for c, v in zip(TOUCHDOWN_COLUMNS, values)}
    out["t_nominal_landing"] = float(t_landing)
    return out


def touchdown_records(records):
    """``(N, TOUCHDOWN_COLUMNS)`` array (NaN rows: no touchdown) and the nominal landing
    time (None when no run touched down) of successful run records."""
    import numpy as np

    from truth_sim.simulator import TOUCHDOWN_COLUMNS

    rows, t_land = [], None
    for rec in records:
        td = rec.get("touchdown")
        if td is None:
            rows.append([np.nan] * len(TOUCHDOWN_COLUMNS))
        else:
            rows.append([td[c] for c in TOUCHDOWN_COLUMNS])
            t_land = td["t_nominal_landing"]
    return np.array(rows, dtype=float).reshape(-1, len(TOUCHDOWN_COLUMNS)), t_land


def touchdown_summary(records):
    """:func:`validation.touchdown.distribution` of successful run records (None when no
    run touched down, e.g. a campaign stopped before landing)."""
    from validation.touchdown import distribution

    values, t_land = touchdown_records(records)
    return None if t_land is None else distribution(values, t_land)


class RunTask:
    """Picklable ``fn(index)`` of a campaign: fly run ``index`` and write its files.

    Returns the run's JSON record (a small dict); the output rows go to disk from the
    worker, so nothing large travels between processes.
    """

    def __init__(self, out_dir, scenario_hash, root_seed, t_end, outputs=None,
                 output_step=None, files=None):
        self.residuals = keeps_residuals(outputs)
        self.out_dir = os.path.abspath(out_dir)
        #: sha256 of the setup files (``manifest.json["files"]``), checked before use
        self.files = dict(files or {})
        self.scenario_hash = scenario_hash
        self.root_seed = int(root_seed)
        self.t_end = t_end
        self.outputs = None if outputs is None else list(outputs)
        self.output_step = output_step

    def identity(self):
        """The campaign identity each run file carries (its manifest's identity keys)."""
        from lunarnav.provenance import code_hash

        return {"scenario_hash": self.scenario_hash, "root_seed": self.root_seed,
                "t_end": None if self.t_end is None else float(self.t_end),
                "code_hash": code_hash(), "outputs": self.outputs,
                "output_step": self.output_step}

    def __call__(self, index):
        from truth_sim.simulator import simulate_run

        setup = _setup_for(self.out_dir, self.scenario_hash, self.t_end, self.files)
        t0 = time.perf_counter()
        res = simulate_run(setup, index, self.root_seed, residuals=self.residuals)
        wall = time.perf_counter() - t0
        pq_path, js_path = run_paths(self.out_dir, index)
        record = {"index": int(index), "status": res.status, "error": res.error,
                  "tick": res.tick, "seed": {"root": self.root_seed, "spawn_key": [int(index)]},
                  "counts": res.counts.tolist(),
                  "throttle_saturation_ticks": res.saturation.tolist(),
                  "touchdown": _touchdown_record(res.touchdown,
                                                 setup.nominal.events["landing"]),
                  "wall_s": round(wall, 4),
                  "draws": _draws_record(setup, index, self.root_seed)}
        if res.ok:
            rows = kept_rows(setup.output_ticks, setup.geo.dt, self.output_step)
            record["rows"] = int(rows.size)
            campaign = dict(self.identity(), seed=record["seed"])
            table = result_table(res, campaign, kept_columns(self.outputs), rows)
            record["sha256"] = _write_parquet_atomic(table, pq_path)
            if self.residuals:
                os.makedirs(os.path.join(self.out_dir, RESIDUALS), exist_ok=True)
                record["residuals_sha256"] = _write_parquet_atomic(
                    residual_table(res, setup.sch.meas_tick, setup.sch.meas_sensor,
                                   setup.geo.dt, campaign), residual_path(self.out_dir, index))
            # the summary's values come from every output time and column, kept or not
            record["checkpoints"] = checkpoint_values(res.table, setup.nominal.events)
        elif os.path.exists(pq_path):
            os.unlink(pq_path)
        atomic_write_json(js_path, record)
        return record


def _draws_record(setup, index, root_seed):
    """``{name: value}`` of the run's deorbit draws (:func:`validation.dispersions.run_draws`),
    or None when they cannot be made (the run fails there too)."""
    from validation.dispersions import run_draws

    try:
        return run_draws(setup, index, root_seed).as_dict()
    except Exception:  # noqa: BLE001 - the run's record says why it failed
        return None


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
        import pyarrow.parquet as pq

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


# ---------------------------------------------------------------- the campaign
def _identity(scenario, root_seed, t_end, outputs=None, output_step=None):
    from lunarnav.provenance import code_hash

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


#: Nominal events at which the campaign summary gives ensemble statistics.
CHECKPOINTS = ("pdi", "braking_end", "landing")
#: Columns summarized: navigation error, relative (to the site) navigation error and
#: dispersion in LVLH (position m, velocity m/s), with the filter's own sigma.
ENSEMBLE_COLUMNS = tuple(f"{w}_{a}" for w in ("err", "err_rel", "disp")
                         for a in ("dr", "cr", "alt")) + tuple(
    f"{w}_{a}" for w in ("err", "disp") for a in ("vdr", "vcr", "valt"))
_SIGMA_OF = {f"err_{a}": f"sig_{a}" for a in ("dr", "cr", "alt", "vdr", "vcr", "valt")}
_SIGMA_OF.update({f"err_rel_{a}": f"sig_rel_{a}" for a in ("dr", "cr", "alt")})


class EnsembleMoments:
    """Ensemble statistics at the checkpoints from running moments, folded as runs land.

    ``indices``: the campaign's run indices. :meth:`add` takes each run's JSON record in
    any order (resumed runs first, then as the executor returns them); the values are
    folded in index order (Welford's mean and sum of squared deviations, and the sum of
    the filter sigmas squared), a run that lands early waiting as a compact vector until
    the runs before it have. So the statistics do not depend on the executor or on a
    resume, and the campaign keeps a few numbers per checkpoint and column, not the runs.
    """

    _NAMES = list(ENSEMBLE_COLUMNS) + sorted(set(_SIGMA_OF.values()))

    def __init__(self, indices):
        self._order = indices if isinstance(indices, range) else list(indices)
        self._next = 0
        self._waiting = {}
        self._points = None  # checkpoint names and times, from the first successful run
        self.runs = 0
        self._mean = self._m2 = None

    def add(self, index, record):
        """Take run ``index``'s record (a failed run, status != 0, is left out)."""
        import numpy as np

        value = None
        if record["status"] == 0:
            cps = record["checkpoints"]
            value = (cps, np.array([[cp["values"][c] for c in self._NAMES]
                                    for cp in cps.values()], dtype=float))
        self._waiting[index] = value
        while self._next < len(self._order) and self._order[self._next] in self._waiting:
            self._fold(self._waiting.pop(self._order[self._next]))
            self._next += 1

    def _fold(self, value):
        import numpy as np

        if value is None:
            return
        cps, x = value
        if self._points is None:
            self._points = [(name, cp["t"]) for name, cp in cps.items()]
            self._mean = np.zeros_like(x)
            self._m2 = np.zeros_like(x)
        self.runs += 1
        d = x - self._mean
        self._mean += d / self.runs
        self._m2 += d * (x - self._mean)

    def statistics(self):
        """``{checkpoint: {"t": s, "runs": n, "columns": {col: {...}}}}`` ({} without
        runs): for each of :data:`ENSEMBLE_COLUMNS` the mean, the sample standard
        deviation, 3-sigma and, for navigation errors, the RMS of the filter's own sigma
        over the runs (of the runs folded so far: all of them once every run has landed)."""
        import numpy as np

        if not self.runs:
            return {}
        col = {c: j for j, c in enumerate(self._NAMES)}
        out = {}
        for i, (name, t) in enumerate(self._points):
            stats = {}
            for c in ENSEMBLE_COLUMNS:
                sd = (float(np.sqrt(self._m2[i, col[c]] / (self.runs - 1))) if self.runs > 1
                      else None)
                entry = {"mean": float(self._mean[i, col[c]]), "sigma": sd,
                         "three_sigma": None if sd is None else 3.0 * sd}
                if c in _SIGMA_OF:
                    k = col[_SIGMA_OF[c]]
                    # mean of squares = mean^2 + M2 / n
                    entry["filter_sigma_rms"] = float(np.sqrt(
                        self._mean[i, k] ** 2 + self._m2[i, k] / self.runs))
                stats[c] = entry
            out[name] = {"t": t, "runs": self.runs, "columns": stats}
        return out


def ensemble_statistics(records):
    """Ensemble statistics at the checkpoints (:meth:`EnsembleMoments.statistics`) of the
    runs' records, in index order; failed runs are left out. No pass over the rows: each
    run's record carries its values there (:func:`checkpoint_values`)."""
    moments = EnsembleMoments(range(len(records)))
    for k, rec in enumerate(records):
        moments.add(k, rec)
    return moments.statistics()


_ROWS = (("nav position (m)", "err", ("dr", "cr", "alt")),
         ("nav velocity (m/s)", "err", ("vdr", "vcr", "valt")),
         ("nav position rel. site (m)", "err_rel", ("dr", "cr", "alt")),
         ("dispersion position (m)", "disp", ("dr", "cr", "alt")),
         ("dispersion velocity (m/s)", "disp", ("vdr", "vcr", "valt")))


def format_ensemble(ensemble):
    """Text tables of :func:`ensemble_statistics`: 3-sigma (and the filter's own 3-sigma)
    per checkpoint, LVLH downrange / cross-track / altitude."""
    def num(v):
        return "-" if v is None else f"{v:.4g}"

    lines = []
    for name, point in ensemble.items():
        lines.append(f"{name} (t = {point['t']:.1f} s, {point['runs']} runs), 3-sigma: "
                     "downrange, cross-track, altitude [filter's own]")
        for label, what, axes in _ROWS:
            cells = []
            for a in axes:
                e = point["columns"][f"{what}_{a}"]
                cell = num(e["three_sigma"])
                if "filter_sigma_rms" in e:
                    cell += f" [{num(3.0 * e['filter_sigma_rms'])}]"
                cells.append(cell)
            lines.append(f"  {label:<28s} " + ", ".join(cells))
    return "\n".join(lines)


def run_campaign(scenario, out_dir, root_seed, runs=None, only=None, executor=None, t_end=None,
                 force=False, progress=True, outputs=None, output_step=None):
    """Run (or resume) a campaign and write its directory.

    Parameters
    ----------
    scenario : the effective Scenario (sources already selected)
    out_dir : campaign directory (created)
    root_seed : int >= 0; run k uses child k of ``SeedSequence(root_seed)``
    runs : number of runs (indices 0 .. runs-1), or ``only``: explicit run indices
    executor : a :class:`validation.executors.Executor` (default serial)
    t_end : optional end time of every run (s from deorbit start)
    force : replace a directory holding another campaign
    progress : show a tqdm progress bar (rate, ETA) on stderr
    outputs : output groups to store (names of :data:`truth_sim.simulator.OUTPUT_GROUPS`;
        default all), :func:`check_outputs`
    output_step : seconds between stored rows (a multiple of the scenario's output
        interval; default every output time); the last row is always stored. The
        summary's ensemble statistics use every row and column whatever is stored.

    Returns
    -------
    dict with ``runs_completed``, ``runs_failed``, ``runs_reused`` (found done on disk),
    ``runs_rejected`` (stored runs found damaged and run again: index and reason, also
    on stderr), ``wall_s``, ``results`` (the results folder) and ``ensemble``.
    """
    from validation.executors import SerialExecutor

    t_start = time.perf_counter()
    indices = _run_indices(runs, only)  # a range for --runs: planning does not grow with it
    if int(root_seed) < 0:
        raise CampaignError(f"--seed must be >= 0, got {root_seed}")
    outputs, output_step = check_outputs(outputs, output_step,
                                         scenario.simulation.output_interval)
    check_disk(out_dir, len(indices), RUN_OVERHEAD_BYTES)  # at once, before any work
    identity = _identity(scenario, root_seed, t_end, outputs, output_step)
    os.makedirs(out_dir, exist_ok=True)
    _prepare_dir(out_dir, identity, force)
    executor = executor if executor is not None else SerialExecutor()
    start = getattr(executor, "start", None)
    if start is not None:  # workers come up while the nominal is built
        start()
    expected_rows, files = _write_setup(out_dir, scenario, identity, t_end)
    tally = _Tally(indices)
    todo, rejected = _stored_runs(out_dir, indices, expected_rows, tally.add)
    reused = len(indices) - len(todo)
    check_disk(out_dir, len(todo), bytes_per_run(expected_rows, len(kept_columns(outputs)) + 1))
    for name in (RUNS_DIR, RESULTS):
        os.makedirs(os.path.join(out_dir, name), exist_ok=True)
    task = RunTask(out_dir, identity["scenario_hash"], root_seed, t_end, outputs, output_step,
                   files)
    try:
        _fly(executor, task, todo, tally, len(indices), progress)
    except OSError as exc:
        _environment(exc, out_dir, tally.count, len(indices))
    results = os.path.join(out_dir, RESULTS)
    ensemble = tally.moments.statistics()
    failures = [tally.failures[k] for k in sorted(tally.failures)]
    dispersions = _write_dispersions(out_dir, indices, tally.failures, identity, files, t_end)
    summary = {"runs_completed": len(indices) - len(failures), "runs_failed": len(failures),
               "runs_reused": reused, "runs_rejected": rejected,
               "saturated_runs": saturation_summary(tally.saturated),
               "touchdown": touchdown_summary([tally.landed[k] for k in sorted(tally.landed)]),
               "wall_s": round(time.perf_counter() - t_start, 3),
               "results": results, "ensemble": ensemble}
    atomic_write_json(os.path.join(out_dir, SUMMARY),
                      dict(summary, failures=failures, indices=[indices[0], indices[-1]]
                           if indices else [], n_runs=len(indices), dispersions=dispersions))
    return summary


#: Saturated runs a summary names (the count covers them all).
NAMED_SATURATED = 50


def saturation_summary(saturated):
    """``{"count", "runs" (the first NAMED_SATURATED indices), "ticks_at_max",
    "ticks_at_min"}`` of ``{run: [ticks at the maximum throttle, at the minimum]}``."""
    runs = sorted(saturated)
    return {"count": len(runs), "runs": runs[:NAMED_SATURATED],
            "ticks_at_max": int(sum(saturated[k][0] for k in runs)),
            "ticks_at_min": int(sum(saturated[k][1] for k in runs))}


def saturation_line(sat, applied, runs):
    """One line on the runs whose thrust command left the engine's throttle range
    (:func:`saturation_summary` ``sat``; ``applied``: ``vehicle.throttle_saturation``)."""
    if not sat["count"]:
        return f"no run's thrust command left the engine's throttle range ({runs} runs)"
    named = ", ".join(map(str, sat["runs"])) + (" ..." if sat["count"] > len(sat["runs"]) else "")
    what = ("cut to the range (vehicle.throttle_saturation = true); LinCov, linear, does not see "
            "saturation, so these runs can differ from its prediction" if applied else
            "flown as commanded (vehicle.throttle_saturation = false: the engine gives what "
            "the linear analysis assumes, beyond its range)")
    return (f"{sat['count']} of {runs} runs commanded thrust outside the engine's throttle "
            f"range (runs {named}; {sat['ticks_at_max']} ticks above the maximum, "
            f"{sat['ticks_at_min']} below the minimum): {what}")


def stored_records(out_dir):
    """The readable JSON records of the runs in the campaign folder ``out_dir``, in index
    order."""
    folder = os.path.join(out_dir, RUNS_DIR)
    out = []
    for name in sorted(os.listdir(folder)) if os.path.isdir(folder) else []:
        if not (name.startswith("run_") and name.endswith(".json")):
            continue
        try:
            with open(os.path.join(folder, name)) as fh:
                rec = json.load(fh)
        except (OSError, ValueError):
            continue
        if isinstance(rec, dict) and "index" in rec and "status" in rec:
            out.append(rec)
    return out


def saturation_of(records):
    """:func:`saturation_summary` of run records (:func:`stored_records`)."""
    saturated = {}
    for rec in records:
        sat = rec.get("throttle_saturation_ticks") or [0, 0]
        if any(sat):
            saturated[int(rec["index"])] = [int(x) for x in sat]
    return saturation_summary(saturated)


def _write_dispersions(out_dir, indices, failures, identity, files, t_end):
    """Write the folder's :data:`DISPERSIONS` file: a row per run recorded in the folder
    (the runs of this command and any stored before), its status and its deorbit draws,
    recomputed from the seed (:func:`validation.dispersions.run_draws`); returns ``{"file",
    "runs", "sha256"}`` for the summary."""
    from validation.dispersions import write_dispersions

    wanted = indices if isinstance(indices, range) else set(indices)
    runs, status = [], []
    for k in recorded_runs(out_dir):
        if k in wanted:
            st = failures[k]["status"] if k in failures else 0
        else:  # stored by an earlier command in this folder
            st = _record_status(out_dir, k)
            if st is None:
                continue
        runs.append(k)
        status.append(st)
    setup = _setup_for(out_dir, identity["scenario_hash"], t_end, files)
    digest = write_dispersions(os.path.join(out_dir, DISPERSIONS), setup, runs, status,
                               identity["root_seed"], identity=identity)
    return {"file": DISPERSIONS, "runs": len(runs), "sha256": digest}


def _record_status(out_dir, index):
    """The status in run ``index``'s record, or None when it cannot be read."""
    try:
        with open(run_paths(out_dir, index)[1]) as fh:
            status = json.load(fh).get("status")
    except (OSError, ValueError, AttributeError):
        return None
    return status if isinstance(status, int) else None


def _run_indices(runs, only):
    """The sorted run indices of ``--runs N`` (0 .. N-1) or ``--only`` (exactly one given)."""
    if (runs is None) == (only is None):
        raise CampaignError("give exactly one of --runs or --only")
    if only is not None:
        indices = sorted({int(k) for k in only})
        if any(k < 0 for k in indices):
            raise CampaignError("--only: run indices must be >= 0")
        return indices
    if int(runs) < 0:
        raise CampaignError(f"--runs must be >= 0, got {runs}")
    return range(int(runs))


def _environment(exc, out_dir, stored, total):
    """Re-raise the OSError ``exc`` met while flying as an :class:`EnvironmentFault`
    naming the path and the runs kept (no space left, a read-only or vanished folder);
    any other error as it is."""
    fault = environment_fault(exc)
    if fault is None:
        raise exc
    what, todo = fault
    raise EnvironmentFault(f"{what}; {stored} of {total} runs are stored in {out_dir} (each "
                           f"file written atomically: none is partial); {todo} and run the "
                           "same command again to resume") from None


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

    from lunarnav.provenance import nominal_provenance
    from trajectory.design import build_nominal
    from truth_sim.simulator import prepare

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


class _Tally:
    """What a campaign keeps of its runs' records as they come: the running moments of
    the checkpoint values (:class:`EnsembleMoments`) and the failed runs."""

    def __init__(self, indices):
        self.moments = EnsembleMoments(indices)
        self.failures = {}
        self.saturated = {}  # run -> [ticks at the maximum throttle, at the minimum]
        self.landed = {}     # run -> its record (successful runs), for the touchdown
        self.count = 0  # records taken: the runs stored

    def add(self, index, record):
        self.count += 1
        self.moments.add(index, record)
        sat = record.get("throttle_saturation_ticks") or [0, 0]
        if any(sat):
            self.saturated[index] = [int(x) for x in sat]
        if record["status"] == 0:
            self.landed[index] = {"touchdown": record.get("touchdown")}
        if record["status"] != 0:
            self.failures[index] = {"index": index, "seed": record["seed"],
                                    "error": record["error"], "status": record["status"]}


class _Todo:
    """The runs of ``indices`` not in ``done``, produced as they are asked for (a
    campaign of a billion runs is not a list of a billion numbers)."""

    def __init__(self, indices, done):
        self.indices, self.done = indices, done

    def __len__(self):
        return len(self.indices) - len(self.done)

    def __iter__(self):
        return (k for k in self.indices if k not in self.done)


def recorded_runs(out_dir):
    """The sorted indices of the runs with a record file in the folder ``out_dir``."""
    try:
        names = os.listdir(os.path.join(out_dir, RUNS_DIR))
    except FileNotFoundError:
        names = []
    return sorted(int(n[4:-5]) for n in names
                  if n.startswith("run_") and n.endswith(".json") and n[4:-5].isdigit())


def _stored_runs(out_dir, indices, expected_rows, on_record):
    """``(todo, rejected)``: the runs still to fly (:class:`_Todo`) and the stored runs
    found damaged (reported on stderr; flown again); each verified stored run's record
    goes to ``on_record(index, record)``. Only the records on disk are looked at."""
    wanted = indices if isinstance(indices, range) else set(indices)
    done, rejected = set(), []
    for k in recorded_runs(out_dir):
        if k not in wanted:
            continue
        rec = verify_run(out_dir, k, expected_rows, rejected)
        if rec is not None:
            on_record(k, rec)
            done.add(k)
    todo = _Todo(indices, done)
    for r in rejected:
        print(f"mc: stored run {r['index']} rejected, running it again: {r['reason']}",
              file=sys.stderr)
    return todo, rejected


def _fly(executor, task, todo, tally, total, progress):
    """Fly the runs ``todo`` on ``executor``, handing each record to ``tally`` as it lands,
    with a tqdm progress bar (rate, ETA, failures) on stderr when ``progress`` (None: only
    when stderr is a terminal)."""
    bar = None
    if progress is not False:
        from tqdm import tqdm

        bar = tqdm(total=total, initial=total - len(todo), unit="run", file=sys.stderr,
                   dynamic_ncols=True, smoothing=0.1, desc="mc",
                   disable=None if progress is None else False)
    try:
        for k, rec in executor.map_runs(task, todo):
            tally.add(k, rec)
            if bar is not None:
                bar.update(1)
                if tally.failures:
                    bar.set_postfix(failed=len(tally.failures))
    finally:
        if bar is not None:
            bar.close()


def result_files(out_dir):
    """The Parquet files of the campaign's successful runs, in index order (a run counts
    when its record says it succeeded; a file without one, left by a kill, does not)."""
    files = []
    folder = os.path.join(out_dir, RESULTS)
    names = sorted(f for f in os.listdir(folder) if f.startswith("run_")
                   and f.endswith(".parquet")) if os.path.isdir(folder) else []
    for name in names:
        js_path = os.path.join(out_dir, RUNS_DIR, name[:-len(".parquet")] + ".json")
        try:
            with open(js_path) as fh:
                if json.load(fh).get("status") == 0:
                    files.append(os.path.join(folder, name))
        except (OSError, ValueError):
            continue
    return files


def stored_columns(out_dir):
    """The columns the campaign in ``out_dir`` stores (``run``, ``t`` and its kept output
    groups), from its manifest (campaigns that predate ``--outputs`` store them all)."""
    man = read_manifest(out_dir) or {}
    return list(man.get("columns") or ["run", *kept_columns(man.get("outputs"))])


def require_columns(out_dir, columns, what):
    """Raise :class:`CampaignError` when the campaign in ``out_dir`` did not keep every one
    of ``columns`` (``what`` names the consumer), naming the output groups to keep."""
    from truth_sim.simulator import OUTPUT_GROUPS

    missing = [c for c in columns if c not in set(stored_columns(out_dir))]
    if missing:
        groups = [g for g, cs in OUTPUT_GROUPS.items() if set(cs) & set(missing)]
        raise CampaignError(f"{what} needs output column(s) {', '.join(missing[:6])}"
                            f"{' ...' if len(missing) > 6 else ''}, which the campaign in "
                            f"{out_dir} did not keep: keep output group(s) "
                            f"{', '.join(groups)} (--outputs)")


def load_results(out_dir, columns=None):
    """The results of a campaign (its successful runs, index order) as a pandas DataFrame;
    only ``columns`` if given, else every stored column (a 1000-run campaign holds about
    1.2 GB of float64 in all its columns)."""
    import pyarrow.dataset as ds

    files = result_files(out_dir)
    cols = stored_columns(out_dir) if columns is None else list(columns)
    require_columns(out_dir, cols, "load_results")
    if not files:
        import pandas as pd

        return pd.DataFrame({c: pd.Series(dtype="int64" if c == "run" else "float64")
                             for c in cols})
    return ds.dataset(files, format="parquet").to_table(columns=cols).to_pandas()
