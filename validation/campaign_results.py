"""A campaign's results read back and summarized.

The run files and records of a campaign folder (:func:`load_results`, :func:`result_files`,
:func:`stored_records`, :func:`stored_columns`, the residual files and each file's Parquet
metadata), the ensemble statistics at the checkpoints from the runs' records
(:class:`EnsembleMoments`, :func:`ensemble_statistics`, :func:`format_ensemble`), the runs whose
thrust command saturated and the touchdown distribution. Importing it loads neither numpy,
pyarrow, pandas nor the simulator (:mod:`validation.campaign_folder`): those are imported where
used.
"""

import json
import os

from validation.campaign_folder import (RESULTS, RUNS_DIR, CampaignError, kept_columns,
                                        read_manifest, residual_path, verified_bytes)


def residual_files(out_dir):
    """``[(run index, path, sha256)]`` of the residual files of the campaign's successful
    runs, in index order, the sha256 from each run's record (:func:`read_residuals`
    checks it before parsing)."""
    return [(int(r["index"]), residual_path(out_dir, r["index"]), r["residuals_sha256"])
            for r in stored_records(out_dir)
            if r["status"] == 0 and "residuals_sha256" in r]


def read_residuals(path, sha256):
    """The residual table (pyarrow) of one run, refused unless its bytes match ``sha256``."""
    import pyarrow as pa  # here: mc checks the disk first
    import pyarrow.parquet as pq  # here: mc checks the disk first

    return pq.read_table(pa.BufferReader(verified_bytes(path, sha256)))


def parquet_metadata(path):
    """``(units, campaign)`` of a run file, from its Parquet metadata alone: ``{column:
    unit}`` and the campaign's identity (root seed, scenario hash, code identity, t_end),
    the run index and its seed."""
    import pyarrow.parquet as pq  # here: mc checks the disk first

    meta = pq.read_schema(path).metadata or {}
    units = json.loads(meta.get(b"lunarnav.units", b"{}"))
    campaign = json.loads(meta.get(b"lunarnav.campaign", b"{}"))
    return units, campaign


def touchdown_records(records):
    """``(N, TOUCHDOWN_COLUMNS)`` array (NaN rows: no touchdown) and the nominal landing
    time (None when no run touched down) of successful run records."""
    import numpy as np  # here: mc checks the disk first

    from truth_sim.simulator import TOUCHDOWN_COLUMNS  # here: mc checks the disk first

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
    from validation.touchdown import distribution  # here: mc checks the disk first

    values, t_land = touchdown_records(records)
    return None if t_land is None else distribution(values, t_land)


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
        import numpy as np  # here: mc checks the disk first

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
        import numpy as np  # here: mc checks the disk first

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
        import numpy as np  # here: mc checks the disk first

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
    from truth_sim.simulator import OUTPUT_GROUPS  # here: mc checks the disk first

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
    import pyarrow.dataset as ds  # here: mc checks the disk first

    files = result_files(out_dir)
    cols = stored_columns(out_dir) if columns is None else list(columns)
    require_columns(out_dir, cols, "load_results")
    if not files:
        import pandas as pd  # here: mc checks the disk first

        return pd.DataFrame({c: pd.Series(dtype="int64" if c == "run" else "float64")
                             for c in cols})
    return ds.dataset(files, format="parquet").to_table(columns=cols).to_pandas()
