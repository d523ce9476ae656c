"""Flying a campaign: :func:`run_campaign` and the task that flies one run.

:func:`run_campaign` checks the options and the folder, writes the setup, finds the stored runs
that hold up, flies the others on an executor with a progress bar and writes the summary and the
dispersions file; :class:`RunTask` (picklable, run in the workers) flies one run and writes its
Parquet tables (:func:`result_table`, :func:`residual_table`) and its JSON record with the values
at the checkpoints (:func:`checkpoint_values`), the touchdown and the deorbit draws. Importing it
loads neither numpy, pyarrow nor the simulator (:mod:`validation.campaign_folder`): those are
imported where used.
"""

import json
import math
import os
import sys
import time

from tqdm import tqdm

from lunarnav.errors import EnvironmentFault, environment_fault
from lunarnav.provenance import code_hash
from validation.campaign_folder import (DISPERSIONS, RESIDUALS, RESULTS, RUN_OVERHEAD_BYTES,
                                        RUNS_DIR, SUMMARY, CampaignError, _identity, _prepare_dir,
                                        _record_status, _write_parquet_atomic, _write_setup,
                                        atomic_write_json, bytes_per_run, check_disk, check_outputs,
                                        keeps_residuals, kept_columns, kept_rows, load_setup_files,
                                        recorded_runs, residual_path, run_paths, verify_run)
from validation.campaign_results import (_SIGMA_OF, CHECKPOINTS, ENSEMBLE_COLUMNS, EnsembleMoments,
                                         saturation_summary, touchdown_summary)
from validation.executors import SerialExecutor

# ---------------------------------------------------------------- one run (worker side)
#: The prepared setup of the campaign a worker flies: one entry at most, keyed by the
#: campaign's directory, scenario, end time and the code identity.
_SETUPS = {}


def _setup_for(out_dir, scenario_hash, t_end, files):
    key = (os.path.abspath(out_dir), scenario_hash, t_end, code_hash(),
           tuple(sorted((files or {}).items())))
    setup = _SETUPS.get(key)
    if setup is None:
        from truth_sim.simulator import prepare  # here: mc checks the disk first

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
    import numpy as np  # here: mc checks the disk first
    import pyarrow as pa  # here: mc checks the disk first

    from truth_sim.simulator import OUTPUT_COLUMNS, OUTPUT_UNITS  # here: mc checks the disk first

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
    import numpy as np  # here: mc checks the disk first
    import pyarrow as pa  # here: mc checks the disk first

    from flight_sw.schedule import MEAS_DIM, MEAS_UNIT, SENSORS  # here: mc checks the disk first
    from truth_sim.simulator import RESIDUAL_COLUMNS  # here: mc checks the disk first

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


def checkpoint_values(table, events):
    """A run's values at the summary's checkpoints: ``{checkpoint: {"t": s, "values":
    {column: value}}}`` for :data:`ENSEMBLE_COLUMNS` and the filter sigmas, at the output
    time nearest each of :data:`CHECKPOINTS` inside the run (else at its last time).

    ``table``: the run's (rows, OUTPUT_COLUMNS) array; ``events``: nominal event times, s.
    """
    import numpy as np  # here: mc checks the disk first

    from truth_sim.simulator import OUTPUT_COLUMNS  # here: mc checks the disk first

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
    from truth_sim.simulator import TOUCHDOWN_COLUMNS  # here: mc checks the disk first

    if not math.isfinite(float(values[0])):
        return None
    out = {c: float(v) for c, v in zip(TOUCHDOWN_COLUMNS, values)}
    out["t_nominal_landing"] = float(t_landing)
    return out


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
        return {"scenario_hash": self.scenario_hash, "root_seed": self.root_seed,
                "t_end": None if self.t_end is None else float(self.t_end),
                "code_hash": code_hash(), "outputs": self.outputs,
                "output_step": self.output_step}

    def __call__(self, index):
        from truth_sim.simulator import simulate_run  # here: mc checks the disk first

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
    from validation.dispersions import run_draws  # here: mc checks the disk first

    try:
        return run_draws(setup, index, root_seed).as_dict()
    except Exception:  # noqa: BLE001 - the run's record says why it failed
        return None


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


def _write_dispersions(out_dir, indices, failures, identity, files, t_end):
    """Write the folder's :data:`DISPERSIONS` file: a row per run recorded in the folder
    (the runs of this command and any stored before), its status and its deorbit draws,
    recomputed from the seed (:func:`validation.dispersions.run_draws`); returns ``{"file",
    "runs", "sha256"}`` for the summary."""
    from validation.dispersions import write_dispersions  # here: mc checks the disk first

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
