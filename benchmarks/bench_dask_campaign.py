"""A campaign on a Dask LocalCluster against the same campaign on the local process pool,
run for run (prints; not a timed test).

    python benchmarks/bench_dask_campaign.py                        # 10,000 runs, 60 s each
    python benchmarks/bench_dask_campaign.py --runs 10000 --t-end 0 # full flights (hours)
    python benchmarks/bench_dask_campaign.py --local DIR            # reuse a pool campaign

Both campaigns are flown by ``lunarnav mc`` (``--workers N``, then ``--dask-local N``) with
the same scenario, seed and end time. Then, for every run index, the two run records must
agree (status, error, seed, rows, sha256, update counts, checkpoint values; only the wall
time may differ) and the two Parquet files must be byte-identical (sha256 of each file
read back). Printed: the wall time of each backend and their ratio, and the count of
identical runs; the exit code is 1 when any run differs.
"""

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time


def fly(out, runs, seed, t_end, workers, dask):
    cmd = [sys.executable, "-m", "lunarnav", "mc", "--scenario", "high", "--runs", str(runs),
           "--seed", str(seed), "--out", out, "--no-progress", "--json"]
    cmd += ["--dask-local", str(workers)] if dask else ["--workers", str(workers)]
    if t_end:
        cmd += ["--t-end", repr(float(t_end))]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, stdout=subprocess.PIPE, text=True)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        sys.exit(f"{' '.join(cmd)} exited {proc.returncode}")
    return wall, json.loads(proc.stdout.strip().splitlines()[-1])


def compare(a, b, runs):
    """(identical run count, list of (index, reason)) of campaigns ``a`` and ``b``."""
    from validation.campaign import _sha256 as _sha, run_paths

    same, diffs = 0, []
    for k in range(runs):
        (pa, ja), (pb, jb) = run_paths(a, k), run_paths(b, k)
        with open(ja) as fa, open(jb) as fb:
            ra, rb = json.load(fa), json.load(fb)
        ra.pop("wall_s", None)
        rb.pop("wall_s", None)
        if ra != rb:
            diffs.append((k, "records differ"))
            continue
        if ra["status"] == 0 and not _sha(pa) == _sha(pb) == ra["sha256"]:
            diffs.append((k, "Parquet files differ"))
            continue
        same += 1
    return same, diffs


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=10000)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--t-end", type=float, default=60.0,
                    help="end of every run, s from deorbit (0: the full flight); default 60")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--local", metavar="DIR",
                    help="a finished pool campaign of the same runs, seed and end time")
    ap.add_argument("--keep", metavar="DIR", help="write both campaigns here and keep them")
    args = ap.parse_args()
    root = args.keep or tempfile.mkdtemp(prefix="bench-dask-")
    os.makedirs(root, exist_ok=True)
    local = args.local or os.path.join(root, "local")
    t_local = None
    if not args.local:
        t_local, _ = fly(local, args.runs, args.seed, args.t_end, args.workers, dask=False)
    t_dask, summary = fly(os.path.join(root, "dask"), args.runs, args.seed, args.t_end,
                          args.workers, dask=True)
    same, diffs = compare(local, os.path.join(root, "dask"), args.runs)
    span = f"t_end {args.t_end:g} s" if args.t_end else "full flights"
    print(f"{args.runs} runs ({span}), seed {args.seed}, {args.workers} workers:")
    if t_local is not None:
        print(f"  local process pool: {t_local:.1f} s wall")
    print(f"  Dask LocalCluster:  {t_dask:.1f} s wall"
          + (f"; ratio to the pool: {t_dask / t_local:.2f}" if t_local else ""))
    print(f"  identical runs (record and Parquet bytes): {same} of {args.runs}; "
          f"{summary['runs_failed']} failed runs in both")
    for k, why in diffs[:10]:
        print(f"  run {k}: {why}")
    if not args.keep:
        import shutil

        shutil.rmtree(root, ignore_errors=True)
    sys.exit(1 if diffs else 0)


if __name__ == "__main__":
    main()
