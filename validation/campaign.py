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

# The campaign's code is in three modules, re-exported here (the public names below):
# validation.campaign_folder (layout, manifest, identity, the checks of the stored files),
# validation.campaign_run (run_campaign, RunTask) and validation.campaign_results (reading the
# results, the ensemble statistics and the other summaries).
from validation import campaign_folder as _folder
from validation.campaign_folder import (DISPERSIONS, FORMAT_VERSION, IDENTITY_KEYS,
                                        LEGACY_NOMINAL_FILE, MANIFEST, NOMINAL_FILE,
                                        OPTIONAL_GROUPS, PARQUET_OPTIONS, RESIDUALS, RESULTS,
                                        RUN_OVERHEAD_BYTES, RUNS_DIR, SCENARIO_FILE, SETUP_FILES,
                                        STORED_BYTES_PER_VALUE, SUMMARY, CampaignError,
                                        DiskSpaceError, atomic_write_bytes, atomic_write_json,
                                        bytes_per_run, check_disk, check_outputs, keeps_residuals,
                                        kept_columns, kept_rows, load_setup_files, package_versions,
                                        read_manifest, recorded_runs, residual_path, run_paths,
                                        verified_bytes, verify_run)
from validation.campaign_results import (CHECKPOINTS, ENSEMBLE_COLUMNS, NAMED_SATURATED,
                                         EnsembleMoments, ensemble_statistics, format_ensemble,
                                         load_results, parquet_metadata, read_residuals,
                                         require_columns, residual_files, result_files,
                                         saturation_line, saturation_of, saturation_summary,
                                         stored_columns, stored_records, touchdown_records,
                                         touchdown_summary)
from validation.campaign_run import (RunTask, checkpoint_values, residual_table, result_table,
                                     run_campaign)

__all__ = [
    "MANIFEST", "SCENARIO_FILE", "NOMINAL_FILE", "LEGACY_NOMINAL_FILE", "FORMAT_VERSION",
    "SETUP_FILES", "RUNS_DIR", "RESULTS", "RESIDUALS", "OPTIONAL_GROUPS", "SUMMARY", "DISPERSIONS",
    "PARQUET_OPTIONS", "IDENTITY_KEYS", "CampaignError", "DiskSpaceError", "RUN_OVERHEAD_BYTES",
    "STORED_BYTES_PER_VALUE", "check_disk", "bytes_per_run", "atomic_write_bytes",
    "atomic_write_json", "package_versions", "read_manifest", "verified_bytes", "run_paths",
    "residual_path", "check_outputs", "kept_columns", "keeps_residuals", "kept_rows",
    "load_setup_files", "verify_run", "recorded_runs",
    "residual_files", "read_residuals", "parquet_metadata", "touchdown_records",
    "touchdown_summary", "CHECKPOINTS", "ENSEMBLE_COLUMNS", "EnsembleMoments",
    "ensemble_statistics", "format_ensemble", "NAMED_SATURATED", "saturation_summary",
    "saturation_line", "stored_records", "saturation_of", "result_files", "stored_columns",
    "require_columns", "load_results",
    "result_table", "residual_table", "checkpoint_values", "RunTask", "run_campaign",
]

_sha256 = _folder._sha256  # benchmarks/bench_dask_campaign.py imports it from here
