"""Seeded, resumable Monte Carlo campaigns with tidy Parquet results.

Layout of a campaign directory ``DIR``::

    manifest.json        root seed, scenario content hash, t_end, versions (written first)
    scenario.toml        the effective scenario (sources applied), loaded by the workers
    nominal.pkl          the nominal trajectory (pickle), shared by the workers
    runs/run_000007.parquet   one file per successful run (tidy rows, float64)
    runs/run_000007.json      its record: status, error, seed, rows, sha256 of the Parquet
    results.parquet      all successful runs in index order (written at the end)
    summary.json         counts, the failed runs (index, seed, error) and the ensemble
                         statistics at PDI, end of braking and landing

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
from lunarnav.errors import InputError
from lunarnav.io import atomic_write_bytes  # re-exported for callers

MANIFEST = "manifest.json"
SCENARIO_FILE = "scenario.toml"
NOMINAL_FILE = "nominal.pkl"
RUNS_DIR = "runs"
RESULTS = "results.parquet"
SUMMARY = "summary.json"
#: Keys of the manifest that identify a campaign (a resumed campaign must match them):
#: runs of other code (``code_hash``, :func:`lunarnav.provenance.code_hash`) are never mixed in.
IDENTITY_KEYS = ("scenario_hash", "root_seed", "t_end", "code_hash")


class CampaignError(InputError):
    """A campaign cannot start (its message names the option to change)."""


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
    """Write a pyarrow table atomically; return the sha256 of the file written."""
    import pyarrow.parquet as pq

    with _io.atomic_file(path) as tmp:
        pq.write_table(table, tmp)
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
    """The manifest of a campaign directory, or None."""
    path = os.path.join(out_dir, MANIFEST)
    if not os.path.exists(path):
        return None
    with open(path) as fh:
        return json.load(fh)


def run_paths(out_dir, index):
    """(Parquet path, JSON record path) of run ``index``."""
    base = os.path.join(out_dir, RUNS_DIR, f"run_{int(index):06d}")
    return base + ".parquet", base + ".json"


# ---------------------------------------------------------------- one run (worker side)
#: The prepared setup of the campaign a worker flies: one entry at most, keyed by the
#: campaign's directory, scenario, end time and the code identity.
_SETUPS = {}


def _setup_for(out_dir, scenario_hash, t_end):
    from lunarnav.provenance import code_hash

    key = (os.path.abspath(out_dir), scenario_hash, t_end, code_hash())
    setup = _SETUPS.get(key)
    if setup is None:
        import pickle

        from lunarnav.scenario import load_scenario
        from truth_sim.simulator import prepare

        scenario = load_scenario(os.path.join(out_dir, SCENARIO_FILE))
        if scenario.content_hash != scenario_hash:
            raise CampaignError(f"{out_dir}/{SCENARIO_FILE} does not match the manifest's "
                                "scenario hash")
        with open(os.path.join(out_dir, NOMINAL_FILE), "rb") as fh:
            nominal = pickle.load(fh)
        setup = prepare(scenario, t_end=t_end, nominal=nominal)
        _SETUPS.clear()
        _SETUPS[key] = setup
    return setup


def result_table(result):
    """pyarrow Table of a run's output rows: ``run`` (int64) then OUTPUT_COLUMNS (float64)."""
    import numpy as np
    import pyarrow as pa

    from truth_sim.simulator import OUTPUT_COLUMNS

    n = result.table.shape[0]
    cols = {"run": pa.array(np.full(n, result.index, dtype=np.int64))}
    for j, name in enumerate(OUTPUT_COLUMNS):
        cols[name] = pa.array(np.ascontiguousarray(result.table[:, j]))
    return pa.table(cols)


class RunTask:
    """Picklable ``fn(index)`` of a campaign: fly run ``index`` and write its files.

    Returns the run's JSON record (a small dict); the output rows go to disk from the
    worker, so nothing large travels between processes.
    """

    def __init__(self, out_dir, scenario_hash, root_seed, t_end):
        self.out_dir = os.path.abspath(out_dir)
        self.scenario_hash = scenario_hash
        self.root_seed = int(root_seed)
        self.t_end = t_end

    def __call__(self, index):
        from truth_sim.simulator import simulate_run

        setup = _setup_for(self.out_dir, self.scenario_hash, self.t_end)
        t0 = time.perf_counter()
        res = simulate_run(setup, index, self.root_seed)
        wall = time.perf_counter() - t0
        pq_path, js_path = run_paths(self.out_dir, index)
        record = {"index": int(index), "status": res.status, "error": res.error,
                  "tick": res.tick, "seed": {"root": self.root_seed, "spawn_key": [int(index)]},
                  "counts": res.counts.tolist(), "wall_s": round(wall, 4)}
        if res.ok:
            record["rows"] = int(res.table.shape[0])
            record["sha256"] = _write_parquet_atomic(result_table(res), pq_path)
        elif os.path.exists(pq_path):
            os.unlink(pq_path)
        atomic_write_json(js_path, record)
        return record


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
    return rec


# ---------------------------------------------------------------- the campaign
def _identity(scenario, root_seed, t_end):
    from lunarnav.provenance import code_hash

    return {"scenario_hash": scenario.content_hash, "root_seed": int(root_seed),
            "t_end": None if t_end is None else float(t_end), "code_hash": code_hash()}


def _prepare_dir(out_dir, identity, force):
    man = read_manifest(out_dir)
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
                raise CampaignError(f"--out {out_dir} holds a campaign of another scenario/seed "
                                    f"({diff}); use another --out or --force to replace it")
            _wipe(out_dir)
    elif os.path.isdir(out_dir) and os.listdir(out_dir):
        if not force:
            raise CampaignError(f"--out {out_dir} is not empty and holds no campaign manifest; "
                                "use another --out or --force to write into it")
        _wipe(out_dir)


def _wipe(out_dir):
    shutil.rmtree(os.path.join(out_dir, RUNS_DIR), ignore_errors=True)
    for name in (RESULTS, SUMMARY, MANIFEST, SCENARIO_FILE, NOMINAL_FILE):
        p = os.path.join(out_dir, name)
        if os.path.exists(p):
            os.unlink(p)


#: Rows per row group of ``results.parquet`` (whole runs are gathered up to at least this
#: many): one row group per run would make the file's footer, which the writer keeps in
#: memory, grow with the campaign; larger groups cost memory while they are encoded.
ROWS_PER_ROW_GROUP = 16384


def consolidate(out_dir, indices, records, rows_per_row_group=ROWS_PER_ROW_GROUP):
    """Write ``results.parquet`` (successful runs in index order), streaming run files.

    Runs are gathered into row groups of about ``rows_per_row_group`` rows; only one
    group is held in memory at a time.
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    ok = [k for k in sorted(indices) if records[k]["status"] == 0]
    path = os.path.join(out_dir, RESULTS)
    with _io.atomic_file(path) as tmp:
        writer = None
        group, rows = [], 0
        for j, k in enumerate(ok):
            with pq.ParquetFile(run_paths(out_dir, k)[0]) as pf:
                t = pf.read()
            group.append(t)
            rows += t.num_rows
            if rows >= rows_per_row_group or j == len(ok) - 1:
                batch = pa.concat_tables(group)
                if writer is None:
                    writer = pq.ParquetWriter(tmp, batch.schema)
                writer.write_table(batch, row_group_size=batch.num_rows)
                group, rows, batch = [], 0, None
        if writer is None:
            from truth_sim.simulator import N_OUTPUT_COLUMNS, RunResult

            import numpy as np

            empty = RunResult(0, 0, 0, 0, "", np.zeros((0, N_OUTPUT_COLUMNS)),
                              np.zeros((5, 2), dtype=np.int64))
            pq.write_table(result_table(empty), tmp)
        else:
            writer.close()
    return path


#: Nominal events at which the campaign summary gives ensemble statistics.
CHECKPOINTS = ("pdi", "braking_end", "landing")
#: Columns summarized: navigation error, relative (to the site) navigation error and
#: dispersion in LVLH (position m, velocity m/s), with the filter's own sigma.
ENSEMBLE_COLUMNS = tuple(f"{w}_{a}" for w in ("err", "err_rel", "disp")
                         for a in ("dr", "cr", "alt")) + tuple(
    f"{w}_{a}" for w in ("err", "disp") for a in ("vdr", "vcr", "valt"))
_SIGMA_OF = {f"err_{a}": f"sig_{a}" for a in ("dr", "cr", "alt", "vdr", "vcr", "valt")}
_SIGMA_OF.update({f"err_rel_{a}": f"sig_rel_{a}" for a in ("dr", "cr", "alt")})


def ensemble_statistics(out_dir, events):
    """Ensemble statistics of a finished campaign at its checkpoints.

    For each of :data:`CHECKPOINTS` inside the campaign (else the last output time) and
    each of :data:`ENSEMBLE_COLUMNS`: mean, sample standard deviation, 3-sigma and, for
    navigation errors, the RMS of the filter's own sigma over the runs. Reads only those
    columns at those times from ``results.parquet`` (row group by row group).

    Returns ``{checkpoint: {"t": s, "runs": n, "columns": {col: {...}}}}`` ({} without runs).
    """
    import numpy as np
    import pyarrow.parquet as pq

    path = os.path.join(out_dir, RESULTS)
    pf = pq.ParquetFile(path)
    if pf.metadata.num_rows == 0:
        return {}
    t_all = np.unique(pf.read_row_group(0, columns=["t"]).column("t").to_numpy())
    points = {}
    for name in CHECKPOINTS:
        t_ev = float(events[name])
        if t_ev <= t_all[-1] + 1e-9:
            points[name] = float(t_all[np.argmin(np.abs(t_all - t_ev))])
    if not points:
        points["end"] = float(t_all[-1])
    cols = list(ENSEMBLE_COLUMNS) + sorted(set(_SIGMA_OF.values()))
    table = pq.read_table(path, columns=["t"] + cols,
                          filters=[("t", "in", sorted(set(points.values())))])
    t = table.column("t").to_numpy()
    out = {}
    for name, tc in points.items():
        sel = t == tc
        stats = {}
        for col in ENSEMBLE_COLUMNS:
            x = table.column(col).to_numpy()[sel]
            sd = float(np.std(x, ddof=1)) if x.size > 1 else None
            entry = {"mean": float(np.mean(x)), "sigma": sd,
                     "three_sigma": None if sd is None else 3.0 * sd}
            if col in _SIGMA_OF:
                sg = table.column(_SIGMA_OF[col]).to_numpy()[sel]
                entry["filter_sigma_rms"] = float(np.sqrt(np.mean(sg ** 2)))
            stats[col] = entry
        out[name] = {"t": tc, "runs": int(np.count_nonzero(sel)), "columns": stats}
    return out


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
                 force=False, progress=True):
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

    Returns
    -------
    dict with ``runs_completed``, ``runs_failed``, ``runs_reused`` (found done on disk),
    ``runs_rejected`` (stored runs found damaged and run again: index and reason, also
    on stderr), ``wall_s``, ``results`` (path of results.parquet) and ``ensemble``.
    """
    from validation.executors import SerialExecutor

    t_start = time.perf_counter()
    indices = _run_indices(runs, only)
    if int(root_seed) < 0:
        raise CampaignError(f"--seed must be >= 0, got {root_seed}")
    identity = _identity(scenario, root_seed, t_end)
    os.makedirs(out_dir, exist_ok=True)
    _prepare_dir(out_dir, identity, force)
    executor = executor if executor is not None else SerialExecutor()
    start = getattr(executor, "start", None)
    if start is not None:  # workers come up while the nominal is built
        start()
    expected_rows = _write_setup(out_dir, scenario, identity, t_end)
    os.makedirs(os.path.join(out_dir, RUNS_DIR), exist_ok=True)

    records, todo, rejected = _stored_runs(out_dir, indices, expected_rows)
    reused = len(records)
    task = RunTask(out_dir, identity["scenario_hash"], root_seed, t_end)
    _fly(executor, task, todo, records, len(indices), progress)
    results = consolidate(out_dir, indices, records)
    ensemble = ensemble_statistics(out_dir, _events(out_dir))
    failures = [{"index": k, "seed": records[k]["seed"], "error": records[k]["error"],
                 "status": records[k]["status"]} for k in indices if records[k]["status"] != 0]
    summary = {"runs_completed": len(indices) - len(failures), "runs_failed": len(failures),
               "runs_reused": reused, "runs_rejected": rejected,
               "wall_s": round(time.perf_counter() - t_start, 3),
               "results": results, "ensemble": ensemble}
    atomic_write_json(os.path.join(out_dir, SUMMARY),
                      dict(summary, failures=failures, indices=[indices[0], indices[-1]]
                           if indices else [], n_runs=len(indices)))
    return summary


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
    return list(range(int(runs)))


def _write_setup(out_dir, scenario, identity, t_end):
    """Rows per run; on a new campaign, first write its scenario, nominal and manifest."""
    nom_path = os.path.join(out_dir, NOMINAL_FILE)
    man = read_manifest(out_dir)
    if man is not None and os.path.exists(nom_path) and os.path.exists(
            os.path.join(out_dir, SCENARIO_FILE)):
        return int(man["rows_per_run"])
    import pickle

    from trajectory.design import build_nominal
    from truth_sim.simulator import prepare

    nominal = build_nominal(scenario)
    try:
        setup = prepare(scenario, t_end=t_end, nominal=nominal)
    except ValueError as exc:
        raise CampaignError(f"--t-end: {exc}") from None
    expected_rows = int(setup.output_ticks.shape[0])
    atomic_write_bytes(os.path.join(out_dir, SCENARIO_FILE), scenario.to_toml().encode())
    atomic_write_bytes(nom_path, pickle.dumps(nominal, protocol=pickle.HIGHEST_PROTOCOL))
    man = dict(identity)
    man.update({"scenario_name": scenario.name, "rows_per_run": expected_rows,
                "versions": package_versions(),
                "seeding": "run k: numpy.random.SeedSequence(root_seed, spawn_key=(k,)), "
                           "PCG64", "layout": "one row per run and output time"})
    atomic_write_json(os.path.join(out_dir, MANIFEST), man)
    return expected_rows


def _stored_runs(out_dir, indices, expected_rows):
    """``(records, todo, rejected)``: the verified stored runs, the runs still to fly, and
    the stored runs found damaged (reported on stderr; flown again)."""
    records, todo, rejected = {}, [], []
    for k in indices:
        rec = verify_run(out_dir, k, expected_rows, rejected)
        if rec is None:
            todo.append(k)
        else:
            records[k] = rec
    for r in rejected:
        print(f"mc: stored run {r['index']} rejected, running it again: {r['reason']}",
              file=sys.stderr)
    return records, todo, rejected


def _fly(executor, task, todo, records, total, progress):
    """Fly the runs ``todo`` on ``executor``, adding each record to ``records`` as it lands,
    with a tqdm progress bar (rate, ETA, failures) on stderr when ``progress``."""
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=total, initial=len(records), unit="run", file=sys.stderr,
                   dynamic_ncols=True, smoothing=0.1, desc="mc")
    n_fail = sum(1 for r in records.values() if r["status"] != 0)
    try:
        for k, rec in executor.map_runs(task, todo):
            records[k] = rec
            if rec["status"] != 0:
                n_fail += 1
            if bar is not None:
                bar.update(1)
                if n_fail:
                    bar.set_postfix(failed=n_fail)
    finally:
        if bar is not None:
            bar.close()


def _events(out_dir):
    """The nominal's event times (s), from the campaign's nominal file."""
    import pickle

    with open(os.path.join(out_dir, NOMINAL_FILE), "rb") as fh:
        return dict(pickle.load(fh).events)


def load_results(out_dir, columns=None):
    """The consolidated results of a campaign as a pandas DataFrame (only ``columns`` if
    given: a 1000-run campaign holds about 0.9 GB of float64 in all its columns)."""
    import pandas as pd

    return pd.read_parquet(os.path.join(out_dir, RESULTS),
                           columns=None if columns is None else list(columns))
