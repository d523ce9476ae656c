"""The TRN requirement solved with the Monte Carlo (``study trn-requirements --monte-carlo``).

:mod:`lincov.trn_study` finds, per cell (trajectory, TRN type, region, schedule), the TRN
instrument accuracy at which LinCov's landing relative navigation error is 100 m
3-sigma. Where the closed loop is not linear (coarse angles fixes, single fixes), the
Monte Carlo lands worse than that (``study trn-check``). This module finds the accuracy
``sigma_MC`` at which the *Monte Carlo's* 3-sigma landing relative navigation error (the
root-sum-square of the three LVLH component sigmas about zero, the harness's convention)
equals the requirement.

Method
------
* **Common random numbers.** Every trial accuracy flies the same N runs (same run seeds):
  only the TRN accuracy changes, so the per-run landing errors at two accuracies are
  paired and the response is smooth in sigma.
* **Shared prefix.** Before a region's first fix nothing depends on the TRN accuracy: the
  truth carries the TRN errors at unit sigma and scales them where a measurement reads
  them, and the filter's TRN states, which couple to nothing before the first fix, are set
  to their steady state at the tick before it (:func:`truth_sim.simulator.prepare`). So
  each run is flown once from deorbit to every region's start (one chained pass:
  regions V, IV, ... I), its state kept on disk (truth, estimate, covariance, generator
  state); every trial of every cell of the region continues from it to landing. A
  continued run equals the run flown in one go, bit for bit (tested), and the parent
  checks before each trial that the trial's kernel inputs equal the prefix's wherever the
  prefix read them (:func:`truth_sim.simulator.check_continuation`).
* **Root finding and interval** (:mod:`validation.trn_mc_solve`): secant steps on
  ``ln L`` against ``ln sigma`` from the LinCov solution, with LinCov's slope; the
  interval is a paired bootstrap over runs. The verdict (LinCov holds / optimistic /
  conservative / inconclusive) compares the Monte Carlo's landing error at LinCov's
  accuracy with the requirement and its 10 % band, as ``trn-check`` does.
* **Resumable.** The prefix states (``prefix/``) and every trial's per-run landing errors
  (``trials/``) are written atomically as they finish, as plain data (``.npz`` of arrays
  and JSON, read with ``allow_pickle=False``), and their sha256 recorded in the folder's
  ``manifest.json`` (``files``); a file is checked against it before it is parsed, and one
  that differs is named on stderr and flown again. A rerun with the same inputs and
  flight code (:func:`flight_code_hash`) reuses them (the root finding is deterministic,
  so it asks for the same trials; a trial is keyed by its exact accuracy).

The tasks (:class:`PrefixTask`, :class:`TrialTask`) run on any
:class:`validation.executors.Executor`; with Dask the workers must see ``out_dir`` (a
LocalCluster, or a cluster on a shared file system).
"""

import glob
import hashlib
import inspect
import io
import json
import math
import os
import shutil
import sys
import time

import numpy as np

from flight_sw.schedule import update_counts
from lincov import trn_study as ts
from lincov.trn_cells import REGIONS, SCHEDULE_LABELS, SCHEDULES
from lunarnav.errors import InputError
from lunarnav.io import (NPZ_ERRORS, atomic_write_bytes, atomic_write_json, atomic_write_text,
                         npz_meta, read_json_object, save_figure, write_csv)
from lunarnav.provenance import hash_sources, package_roots
from truth_sim.simulator import (N_OUTPUT_COLUMNS, OUTPUT_COLUMNS, STATUS_EXCEPTION, STATUS_OK,
                                 RunPoint, RunState, check_continuation, copy_state, fly_state,
                                 generator_states, generators_of, initial_state, initial_truth,
                                 prepare, run_generators)
from validation.executors import SerialExecutor
from validation.trn_mc_solve import solve_requirement

#: Runs per task (a prefix chunk file holds this many runs' states per region).
CHUNK = 25
MANIFEST = "manifest.json"
#: Version of the folder's layout (``manifest.json["format_version"]``); 2: prefix chunks
#: and trials are plain data with their sha256 in the manifest (1: pickled chunks).
FORMAT_VERSION = 2
#: ``format`` and ``version`` of a prefix chunk's metadata.
PREFIX_FORMAT = "lunarnav.trn_prefix"
PREFIX_VERSION = 2  # 2: one generator state per error source's stream
RESULT_FILE = "trn_mc.json"
#: Default relative convergence of the Monte Carlo root finding (of L against the
#: requirement). The sampling error of a 3-sigma at 1000 runs is about 2 %.
RTOL = 0.01
_LANDING = ("err_rel_dr", "err_rel_cr", "err_rel_alt")


class TrnMcError(InputError):
    """A Monte Carlo TRN-requirement request is invalid or its folder is inconsistent."""


# ===================================================================== worker side

_SETUPS = {}


def _setup(scenario):
    """The simulator's setup of ``scenario`` (kept per worker, a few at a time)."""
    key = scenario.content_hash
    s = _SETUPS.get(key)
    if s is None:
        if len(_SETUPS) >= 6:
            _SETUPS.clear()
        s = _SETUPS[key] = prepare(scenario)
    return s


def _chunk_runs(k, runs, chunk):
    return range(k * chunk, min((k + 1) * chunk, runs))


def chunk_path(folder, k):
    return os.path.join(folder, f"chunk_{k:05d}.npz")


def chunk_bytes(runs, points):
    """A prefix chunk as ``.npz`` bytes: per region, the RunState arrays of its flown runs
    stacked (``REGION/FIELD``) and the update counts; the runs' status, tick, error and
    generator state in a JSON string (``meta``). No object arrays, no pickle."""
    meta = {"format": PREFIX_FORMAT, "version": PREFIX_VERSION, "runs": list(runs),
            "points": {}}
    arrays = {}
    for region, pts in points.items():
        meta["points"][region] = [
            {"index": int(p.index), "root_seed": int(p.root_seed), "status": int(p.status),
             "tick": int(p.tick), "error": p.error, "rng_state": p.rng_state} for p in pts]
        ok = [p for p in pts if p.ok]
        arrays[f"{region}/counts"] = np.array([p.counts for p in pts], dtype=np.int64)
        for j, name in enumerate(RunState._fields):
            arrays[f"{region}/{name}"] = np.array([p.state[j] for p in ok])
    buf = io.BytesIO()
    np.savez(buf, meta=np.array(json.dumps(meta)), **arrays)
    return buf.getvalue()


def read_chunk(data, region=None, name="prefix chunk"):
    """``(regions, points)`` of a prefix chunk's bytes (:func:`chunk_bytes`): the regions
    it holds and, for ``region``, its RunPoints (else None). Never unpickles; a file that
    is not a chunk of this version raises ValueError naming it."""
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as z:
            meta = npz_meta(z, PREFIX_FORMAT, PREFIX_VERSION, "TRN prefix chunk")
            regions = set(meta["points"])
            if region is None:
                return regions, None
            counts = z[f"{region}/counts"]
            fields = [z[f"{region}/{f}"] for f in RunState._fields]
    except NPZ_ERRORS as exc:
        raise ValueError(f"{name}: not a readable prefix chunk ({exc})") from None
    points, j = [], 0
    for i, p in enumerate(meta["points"][region]):
        state = None
        if p["status"] == 0:
            state = RunState(*(np.array(f[j]) for f in fields))
            j += 1
        points.append(RunPoint(p["index"], p["root_seed"], p["status"], p["tick"], p["error"],
                               state, p["rng_state"], None, np.array(counts[i])))
    return regions, points


def _sha256(data):
    return hashlib.sha256(data).hexdigest()


def verified_bytes(path, expected):
    """``(bytes, None)`` of ``path`` when their sha256 is ``expected``, else ``(None,
    reason)``."""
    try:
        with open(path, "rb") as fh:
            data = fh.read()
    except FileNotFoundError:
        return None, "missing"
    if expected is None:
        return None, "no sha256 recorded in the folder's manifest"
    if _sha256(data) != expected:
        return None, "sha256 differs from the one the folder's manifest records"
    return data, None


class PrefixTask:
    """Flies the runs of one chunk from deorbit to each region's start tick (``legs``:
    ``(region, scenario, tick)`` in time order; leg ``i`` is flown with its scenario from
    the tick of leg ``i-1``) and writes their states to ``chunk_path(folder, k)``; returns
    the file's sha256."""

    def __init__(self, legs, root_seed, runs, chunk, folder):
        self.legs = tuple(legs)
        self.root_seed = int(root_seed)
        self.runs = int(runs)
        self.chunk = int(chunk)
        self.folder = folder

    def __call__(self, k):
        setups = [(region, _setup(sc), int(tick)) for region, sc, tick in self.legs]
        first = setups[0][1]
        out = np.empty((first.output_ticks.shape[0], N_OUTPUT_COLUMNS))
        points = {region: [] for region, _, _ in setups}
        for run in _chunk_runs(k, self.runs, self.chunk):
            rngs = run_generators(self.root_seed, run)
            counts = update_counts()
            try:
                state = initial_state(first, initial_truth(first, rngs))
                status, tick, error = STATUS_OK, 0, ""
            except Exception as exc:  # noqa: BLE001 - recorded as a failed run
                state, status, tick, error = None, STATUS_EXCEPTION, -1, f"{type(exc).__name__}: {exc}"
            for region, setup, t0 in setups:
                if status == STATUS_OK:
                    status, tick, error = fly_state(setup, state, rngs, t0, out, counts)
                ok = status == STATUS_OK
                points[region].append(RunPoint(
                    run, self.root_seed, status, tick, error, copy_state(state) if ok else None,
                    generator_states(rngs) if ok else None, None, counts.copy()))
        data = chunk_bytes(_chunk_runs(k, self.runs, self.chunk), points)
        atomic_write_bytes(chunk_path(self.folder, k), data)
        return _sha256(data)


class TrialTask:
    """Continues the runs of one chunk from ``region``'s start to landing with the
    kernel inputs of ``scenario`` (a cell at one trial accuracy); returns ``(errors
    (n, 3) m, status (n,))``, the landing relative navigation error in LVLH (NaN for a
    failed run). Each chunk is checked against its sha256 (``checksums``: ``{k: hex}``)
    before it is parsed."""

    def __init__(self, scenario, region, runs, chunk, folder, checksums):
        self.scenario = scenario
        self.region = region
        self.runs = int(runs)
        self.chunk = int(chunk)
        self.folder = folder
        self.checksums = dict(checksums)

    def __call__(self, k):
        path = chunk_path(self.folder, k)
        data, why = verified_bytes(path, self.checksums.get(k))
        if data is None:
            raise TrnMcError(f"{path} refused: {why}")
        points = read_chunk(data, self.region, path)[1]
        setup = _setup(self.scenario)
        cols = [OUTPUT_COLUMNS.index(c) for c in _LANDING]
        out = np.empty((setup.output_ticks.shape[0], N_OUTPUT_COLUMNS))
        err = np.full((len(points), 3), np.nan)
        status = np.empty(len(points), dtype=np.int64)
        for i, pt in enumerate(points):
            if not pt.ok:
                status[i] = pt.status
                continue
            out[-1] = np.nan
            status[i], _, _ = fly_state(setup, copy_state(pt.state), generators_of(pt.rng_state),
                                        setup.n_run, out, pt.counts.copy())
            if status[i] == STATUS_OK:
                err[i] = out[-1, cols]
        return err, status


# ===================================================================== parent side


def _tag(scenario):
    return f"{scenario.name}-{scenario.content_hash[:12]}"


#: The packages the flown runs depend on (with this module's tasks): the simulator, the
#: flight software, the models and the trajectory. A change elsewhere (LinCov, the
#: solver, the reports) keeps a folder's prefix states and trials, which are keyed by
#: their exact accuracy; a change here makes the folder one of other inputs.
FLIGHT_PACKAGES = ("lunarnav", "truth_sim", "flight_sw", "trajectory")


def flight_code_hash():
    """sha256 (hex) of the sources of :data:`FLIGHT_PACKAGES` and of the tasks that fly
    the runs here (:class:`PrefixTask`, :class:`TrialTask` and their helpers)."""
    roots = {k: v for k, v in package_roots().items() if k in FLIGHT_PACKAGES}
    h = hashlib.sha256(hash_sources(roots).encode())
    for obj in (_setup, _chunk_runs, chunk_path, chunk_bytes, read_chunk, PrefixTask,
                TrialTask):
        h.update(inspect.getsource(obj).encode())
    h.update(repr(_LANDING).encode())
    return h.hexdigest()


def _manifest(runs, seed, chunk, requirement_m):
    return {"runs": int(runs), "root_seed": int(seed), "chunk": int(chunk),
            "requirement_m": float(requirement_m), "flight_code_hash": flight_code_hash(),
            "format_version": FORMAT_VERSION}


class _Files:
    """The sha256 of the folder's prefix chunks and trials (``manifest.json["files"]``,
    by path relative to the folder), recorded as each is written."""

    def __init__(self, out_dir, manifest, files):
        self.out_dir = out_dir
        self.manifest = manifest
        self.files = dict(files)

    def get(self, path):
        return self.files.get(os.path.relpath(path, self.out_dir))

    def record(self, path, sha):
        self.files[os.path.relpath(path, self.out_dir)] = sha
        atomic_write_json(os.path.join(self.out_dir, MANIFEST),
                          dict(self.manifest, files=self.files))

    def read(self, path, what):
        """The bytes of ``path`` if they match the recorded sha256; else None, naming the
        file on stderr when it exists (it is flown again)."""
        data, why = verified_bytes(path, self.get(path))
        if data is None and why != "missing":
            print(f"trn-mc: {what} {path} refused ({why}), flying it again", file=sys.stderr)
        return data


def _check_folder(out_dir, manifest, force):
    """The folder's :class:`_Files` after checking that it holds a study of ``manifest``
    (or nothing; ``force`` discards a study of other inputs)."""
    path = os.path.join(out_dir, MANIFEST)
    files = {}
    if os.path.exists(path):
        try:
            old = read_json_object(path, TrnMcError, "study")
        except TrnMcError:
            if not force:
                raise
            old = {}
        diff = [k for k in manifest if old.get(k) != manifest[k]]
        if old and old.get("format_version") != FORMAT_VERSION and not force:
            raise TrnMcError(f"--out {out_dir} holds a Monte Carlo TRN study of format version "
                             f"{old.get('format_version', 1)} (pickled prefix states, which "
                             f"lunarnav no longer reads); this lunarnav reads version "
                             f"{FORMAT_VERSION}: use --force to fly it again, or another --out")
        if diff and not force:
            raise TrnMcError(f"--out {out_dir} holds a Monte Carlo TRN study of other inputs "
                             f"({', '.join(diff)} differ); use another --out or --force")
        if diff:
            for name in ("prefix", "trials"):
                shutil.rmtree(os.path.join(out_dir, name), ignore_errors=True)
        elif isinstance(old.get("files"), dict):
            files = old["files"]
    os.makedirs(out_dir, exist_ok=True)
    atomic_write_json(os.path.join(out_dir, MANIFEST), dict(manifest, files=files))
    return _Files(out_dir, manifest, files)


def _readable(data, regions):
    """Whether the prefix chunk ``data`` (bytes, checked; or None) parses and holds every
    one of ``regions``."""
    if data is None:
        return False
    try:
        return set(regions) <= read_chunk(data)[0]
    except ValueError:  # a damaged chunk is flown again
        return False


def _log(progress, text):
    if progress:
        print(text, file=sys.stderr, flush=True)


class _Trajectory:
    """One trajectory of the study: LinCov cells, the prefix, the trials."""

    def __init__(self, scenario, regions, out_dir, runs, seed, chunk, executor, progress,
                 files):
        self.files = files
        self.lin = ts.TrajectoryStudy(scenario, regions=regions, budget=False)
        self.name = self.lin.name
        self.tag = _tag(self.lin.base)
        self.folder = os.path.join(out_dir, "prefix", self.tag)
        self.trials_dir = os.path.join(out_dir, "trials", self.tag)
        self.runs, self.seed, self.chunk = runs, seed, chunk
        self.executor = executor
        self.progress = progress
        self.n_chunks = -(-runs // chunk)
        self._legs = None
        self.prefix_s = 0.0

    def scenario(self, type_, region, schedule, sigma):
        return self.lin.scenario_for(type_, region, schedule, sigma)

    def legs(self, regions):
        """``(region, scenario, start tick)`` of ``regions`` in time order."""
        if self._legs is None:
            legs = []
            for reg in regions:
                sc = self.scenario("position", reg, "start", self.lin.working_sigma["position"])
                setup = prepare(sc, nominal=self.lin.nominal)
                legs.append((reg, sc, int(setup.sch.trn_start_tick), setup))
            legs.sort(key=lambda x: x[2])
            self._legs = legs
        return self._legs

    def prefix(self, regions):
        """Fly (or find on disk) every run's state at each region's start."""
        t0 = time.perf_counter()
        legs = self.legs(regions)
        for (_, _, ta, sa), (_, _, _, sb) in zip(legs, legs[1:]):
            check_continuation(sa, sb, ta)       # leg b continues leg a's state
        os.makedirs(self.folder, exist_ok=True)
        names = [r for r, *_ in legs]
        todo = [k for k in range(self.n_chunks) if not _readable(
            self.files.read(chunk_path(self.folder, k), "prefix chunk"), names)]
        if todo:
            _log(self.progress, f"{self.name}: flying {self.runs} runs to the starts of regions "
                 f"{', '.join(r for r, *_ in legs)} ({len(todo)} of {self.n_chunks} chunks)")
            task = PrefixTask([(r, sc, t) for r, sc, t, _ in legs], self.seed, self.runs,
                              self.chunk, self.folder)
            for k, sha in self.executor.map_runs(task, todo):
                self.files.record(chunk_path(self.folder, k), sha)
        self.prefix_s += time.perf_counter() - t0

    def evaluate(self, type_, region, schedule):
        """``f(sigma) -> (N, 3)`` landing errors of a cell (trials kept on disk)."""
        legs = {r: (t, s) for r, _, t, s in self._legs}
        order = [r for r, *_ in self._legs]
        cell_dir = os.path.join(self.trials_dir, f"{type_}_{region}_{schedule}")

        def f(sigma):
            path = os.path.join(cell_dir, f"sigma_{float(sigma).hex()}.npz")
            data = self.files.read(path, "trial")
            if data is not None:
                try:
                    with np.load(io.BytesIO(data), allow_pickle=False) as z:
                        if z["errors"].shape == (self.runs, 3):
                            return z["errors"]
                except NPZ_ERRORS:  # a damaged trial is flown again
                    pass
            sc = self.scenario(type_, region, schedule, sigma)
            setup = prepare(sc, nominal=self.lin.nominal)
            # the trial equals its prefix legs wherever they ran
            t_prev = 0
            for r in order[:order.index(region) + 1]:
                t, s_leg = legs[r]
                check_continuation(s_leg, setup, t, since=t_prev)
                t_prev = t
            if setup.sch.trn_start_tick != legs[region][0]:
                raise RuntimeError(f"{type_}/{region}/{schedule}: the first fix is not at the "
                                   "region's start")
            t0 = time.perf_counter()
            err = np.full((self.runs, 3), np.nan)
            status = np.zeros(self.runs, dtype=np.int64)
            checksums = {k: self.files.get(chunk_path(self.folder, k))
                         for k in range(self.n_chunks)}
            task = TrialTask(sc, region, self.runs, self.chunk, self.folder, checksums)
            for k, (e, st) in self.executor.map_runs(task, range(self.n_chunks)):
                sl = slice(k * self.chunk, k * self.chunk + e.shape[0])
                err[sl], status[sl] = e, st
            os.makedirs(cell_dir, exist_ok=True)
            buf = io.BytesIO()
            np.savez(buf, errors=err, status=status, sigma=np.float64(sigma))
            atomic_write_bytes(path, buf.getvalue())
            self.files.record(path, _sha256(buf.getvalue()))
            _log(self.progress, f"  {self.name} {type_}/{region}/{schedule}: sigma {sigma:.4g}, "
                 f"{int(np.count_nonzero(status != STATUS_OK))} failed, "
                 f"{time.perf_counter() - t0:.1f} s")
            return err

        return f


def run_mc_study(trajectories=("high", "low"), types=("position", "angles"),
                 regions=("I", "II", "III", "IV", "V"), schedules=("start", "30s", "10s"),
                 runs=1000, seed=0, out_dir="out/study-trn-mc", executor=None,
                 requirement_m=100.0, rtol=RTOL, max_trials=8, confidence=0.95,
                 bootstrap=2000, chunk=CHUNK, force=False, progress=True):
    """Solve the TRN requirement with the Monte Carlo for every LinCov-feasible cell.

    Parameters
    ----------
    trajectories : scenario names, paths or Scenario objects
    types, regions, schedules : subsets of the LinCov study's choices
    runs, seed : Monte Carlo runs per trial (>= 10) and root seed (the same run seeds at
        every trial and cell: common random numbers)
    out_dir : folder of the prefix states, the trials, the manifest and the outputs
    executor : a :class:`validation.executors.Executor` (default: serial)
    requirement_m, rtol, max_trials, confidence, bootstrap : of
        :func:`validation.trn_mc_solve.solve_requirement`
    chunk : runs per task
    force : replace a folder that holds a study of other inputs

    Returns
    -------
    dict ``{"cells": [...], ...}``: per cell the LinCov fields
    (:meth:`lincov.trn_cells.CellResult.to_json`) and those of
    :meth:`validation.trn_mc_solve.McSolution.to_json` (``sigma_mc``,
    ``sigma_mc_interval``, ``sigma_lincov``, ``ratio``, ``trials``, ``verdict``, ...).
    Cells LinCov finds infeasible, or met by any accuracy, are listed without a Monte
    Carlo solution (``verdict`` ``"not solved (LinCov: ...)"``).
    """
    t_start = time.perf_counter()
    runs = int(runs)
    if runs < 10:
        raise TrnMcError(f"runs: at least 10 runs are needed, got {runs}")
    if int(seed) < 0:
        raise TrnMcError(f"seed: expected an integer >= 0, got {seed}")
    if int(chunk) < 1:
        raise TrnMcError(f"chunk: expected >= 1 run per task, got {chunk}")
    req = float(requirement_m)
    if not math.isfinite(req) or req <= 0.0:
        raise TrnMcError(f"requirement_m: expected a positive number of metres, got "
                         f"{requirement_m!r}")
    types = ts._as_tuple(types, ts.TRN_TYPES, "type")
    regions = ts._as_tuple(regions, ts.REGIONS, "region")
    schedules = ts._as_tuple(schedules, ts.SCHEDULES, "schedule")
    trajectories = ts._as_tuple(trajectories, None, "trajectories")
    files = _check_folder(out_dir, _manifest(runs, seed, chunk, req), force)
    executor = executor or SerialExecutor()
    cells = []
    prefix_s = 0.0
    for traj in trajectories:
        tr = _Trajectory(traj, regions, out_dir, runs, int(seed), int(chunk), executor, progress,
                         files)
        lin_cells = []
        for typ in types:
            for reg in regions:
                for sch in schedules:
                    lin_cells.append(tr.lin.solve(typ, reg, sch, requirement_m=req))
        todo = [r for r in lin_cells if r.feasible and math.isfinite(r.required_sigma)]
        solved = {id(r) for r in todo}
        if todo:
            tr.prefix(sorted({r.cell.region for r in todo}, key=ts.REGIONS.index))
        for res in lin_cells:
            rec = res.to_json()
            rec["sigma_lincov"] = rec["required_sigma"]
            if id(res) not in solved:
                why = "cannot meet" if not res.feasible else "any accuracy"
                rec.update(sigma_mc=None, sigma_mc_interval=None, ratio=None, trials=0,
                           verdict=f"not solved (LinCov: {why})")
                cells.append(rec)
                continue
            c = res.cell
            sig = res.required_sigma
            l_hi = tr.lin.landing_error(c.type, c.region, c.schedule, sig * 1.05)
            slope = max(math.log(l_hi / res.landing_error_m) / math.log(1.05), 0.05)
            t0 = time.perf_counter()
            sol = solve_requirement(tr.evaluate(c.type, c.region, c.schedule), sig,
                                    requirement_m=req, rtol=rtol, max_trials=max_trials,
                                    slope=slope, confidence=confidence, bootstrap=bootstrap,
                                    seed=int(seed))
            rec.update(sol.to_json())
            rec["lincov_slope"] = slope
            rec["solve_s"] = time.perf_counter() - t0
            cells.append(rec)
            _log(progress, f"{c.trajectory} {c.type}/{c.region}/{c.schedule}: sigma_MC "
                 f"{_fmt(rec['sigma_mc'])} vs LinCov {sig:.4g} ({rec['verdict']})")
        prefix_s += tr.prefix_s
    out = {"cells": cells, "runs": runs, "root_seed": int(seed), "requirement_m": req,
           "method": _METHOD, "wall_s": time.perf_counter() - t_start, "prefix_s": prefix_s}
    atomic_write_json(os.path.join(out_dir, RESULT_FILE), out)
    return out


_METHOD = ("sigma_MC: secant root of ln L(sigma) = ln(requirement) in ln sigma over trials "
           "flown with common random numbers from a shared prefix; interval: paired "
           "bootstrap over runs of the root of the trials' piecewise-linear ln L - ln sigma "
           "curve (validation.trn_mc_solve)")


def _fmt(x):
    return "-" if x is None else f"{x:.4g}"


# ===================================================================== outputs


def cells_frame(result):
    """One row per cell: the cell, LinCov's and the Monte Carlo's accuracy, interval,
    ratio, trials and verdict (pandas DataFrame)."""
    import pandas as pd  # here: keeps pandas out of the workers (PrefixTask, TrialTask)

    rows = []
    for c in result["cells"]:
        lo, hi = c.get("sigma_mc_interval") or (None, None)
        rows.append({"trajectory": c["trajectory"], "type": c["type"], "region": c["region"],
                     "schedule": c["schedule"], "sigma_lincov": c["sigma_lincov"],
                     "sigma_mc": c["sigma_mc"], "sigma_mc_low": lo, "sigma_mc_high": hi,
                     "ratio": c["ratio"], "trials": c["trials"], "verdict": c["verdict"],
                     "status": c.get("status", "not solved"),
                     "lincov_landing_mc_m": c.get("lincov_landing_mc_m"),
                     "smallest_landing_mc_m": min(c["trial_landing_3sigma_m"])
                     if c.get("trial_landing_3sigma_m") else None})
    return pd.DataFrame(rows)


def markdown(result):
    """The Monte Carlo requirement table (Markdown), one table per trajectory and type."""
    frame = cells_frame(result)
    lines = [f"Monte Carlo: {result['runs']} runs per trial (root seed {result['root_seed']}), "
             f"requirement {result['requirement_m']:g} m 3-sigma; {result['method']}.", ""]

    def val(x, typ):
        if x is None or (isinstance(x, float) and not math.isfinite(x)):
            return "-"
        return f"{x:.3g} m" if typ == "position" else f"{x:.3g} rad"

    for (traj, typ), g in frame.groupby(["trajectory", "type"], sort=False):
        lines += [f"### {traj}, {typ} TRN", "",
                  "| region | schedule | LinCov | Monte Carlo [95 % interval] | MC / LinCov "
                  "| MC 3-sigma at LinCov's (m) | verdict |",
                  "| --- | --- | --- | --- | --- | --- | --- |"]
        for _, r in g.iterrows():
            mc = val(r.sigma_mc, typ)
            if r.status == "cannot meet":
                mc = f"cannot meet ({r.smallest_landing_mc_m:.0f} m at best)"
            elif r.status == "any accuracy":
                mc = "any accuracy"
            if r.sigma_mc_low is not None and not (isinstance(r.sigma_mc_low, float)
                                                   and math.isnan(r.sigma_mc_low)):
                mc += f" [{val(r.sigma_mc_low, typ)}, {val(r.sigma_mc_high, typ)}]"
            ratio = "-" if r.ratio is None or (isinstance(r.ratio, float) and math.isnan(r.ratio)) \
                else f"{r.ratio:.2f}"
            lmc = r.lincov_landing_mc_m
            lmc = "-" if lmc is None or (isinstance(lmc, float) and math.isnan(lmc)) else f"{lmc:.0f}"
            lines.append(f"| {r.region} | {SCHEDULE_LABELS[r.schedule]} | "
                         f"{val(r.sigma_lincov, typ)} | {mc} | {ratio} | {lmc} | {r.verdict} |")
        lines.append("")
    return "\n".join(lines)


def plot_grids(result):
    """Figure: per trajectory (rows) and TRN type (columns), the grid of sigma_MC /
    sigma_LinCov (colour, log scale), the cells where LinCov is optimistic outlined."""
    import matplotlib  # here: keeps matplotlib out of the workers

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # here: pyplot only once the Agg backend is chosen
    from matplotlib.colors import LogNorm  # here: keeps matplotlib out of the workers

    frame = cells_frame(result)
    trajs = list(dict.fromkeys(frame.trajectory))
    types = list(dict.fromkeys(frame.type))
    fig, axes = plt.subplots(len(trajs), len(types), figsize=(5.2 * len(types),
                                                             2.9 * len(trajs)), squeeze=False)
    norm = LogNorm(vmin=0.25, vmax=4.0)
    im = None
    for a, traj in enumerate(trajs):
        for b, typ in enumerate(types):
            ax = axes[a][b]
            g = frame[(frame.trajectory == traj) & (frame.type == typ)]
            regs = [r for r in REGIONS if r in set(g.region)]
            schs = [s for s in SCHEDULES if s in set(g.schedule)]
            grid = np.full((len(schs), len(regs)), np.nan)
            for _, r in g.iterrows():
                if r.ratio is not None and not (isinstance(r.ratio, float) and math.isnan(r.ratio)):
                    grid[schs.index(r.schedule), regs.index(r.region)] = r.ratio
            im = ax.imshow(grid, cmap="RdBu", norm=norm, aspect="auto")
            for _, r in g.iterrows():
                i, j = schs.index(r.schedule), regs.index(r.region)
                if r.verdict.startswith("not solved"):
                    text, colour = "LinCov:\n" + r.verdict.split(": ", 1)[1].rstrip(")"), "0.5"
                elif r.status == "cannot meet":
                    text, colour = "MC:\ncannot meet", "black"
                else:
                    text, colour = f"{grid[i, j]:.2f}", "black"
                if r.verdict == "LinCov optimistic":
                    ax.add_patch(plt.Rectangle((j - 0.5, i - 0.5), 1, 1, fill=False, lw=2.5,
                                               ec="black"))
                    text += "\noptimistic"
                ax.text(j, i, text, ha="center", va="center", fontsize=7, color=colour)
            ax.set_xticks(range(len(regs)), regs)
            ax.set_yticks(range(len(schs)), [SCHEDULE_LABELS[s] for s in schs], fontsize=8)
            ax.set_xlabel("region", fontsize=8)
            ax.set_title(f"{traj}, {typ} TRN", fontsize=9)
    fig.subplots_adjust(left=0.1, right=0.86, bottom=0.08, top=0.9, wspace=0.35, hspace=0.45)
    if im is not None:
        cax = fig.add_axes([0.89, 0.15, 0.02, 0.7])
        fig.colorbar(im, cax=cax, label="sigma_MC / sigma_LinCov")
    fig.suptitle("TRN accuracy meeting the requirement: Monte Carlo against LinCov "
                 "(outlined: LinCov optimistic)", fontsize=10)
    return fig


def write_outputs(result, out_dir, plots=True, figure_format="png"):
    """``trn_mc.csv``, ``trn_mc.md`` and (with ``plots``) ``trn_mc_grids.png`` (or .svg,
    .pdf: ``figure_format``) in ``out_dir``; returns the paths."""
    paths = [os.path.join(out_dir, "trn_mc.csv"), os.path.join(out_dir, "trn_mc.md")]
    write_csv(cells_frame(result), paths[0])
    atomic_write_text(paths[1], markdown(result))
    if plots:
        paths.append(os.path.join(out_dir, f"trn_mc_grids.{figure_format}"))
        save_figure(plot_grids(result), paths[-1])
    return paths


def stored_trials(out_dir):
    """Paths of the trial files kept in ``out_dir`` (for reports and tests)."""
    return sorted(glob.glob(os.path.join(out_dir, "trials", "*", "*", "sigma_*.npz")))
