"""Memory and disk of ``lunarnav validate`` at N full runs (prints; not a timed test).

    python benchmarks/bench_campaign_memory.py              # 1000 runs, high, seed 1
    python benchmarks/bench_campaign_memory.py --runs 10000 # the 10,000-run figure (hours)

Figures printed:

* the peak memory of the whole command: the sum over its process tree (parent, fork
  server, workers) of the proportional set size (PSS: a page shared by forked workers
  counts once in total), sampled every 0.25 s, and its ratio to the 1 GB target; the
  largest single process's resident set;
* the campaign folder's size on disk, and scaled to 1000 runs (the run files scaled, the
  nominal, scenario and manifest once) with its ratio to the 1.2 GB target;
* the wall time and the verdict.

Run it on a warm numba cache (a first run after a model edit compiles the kernel, whose
compiler peaks near 0.8 GB on its own).
"""

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time


def _children(pid, kids):
    out = [pid]
    for k in kids.get(pid, []):
        out += _children(k, kids)
    return out


def tree_memory(root):
    """(sum of PSS, largest RSS) over the process tree of ``root``, in kB (Linux /proc)."""
    kids = {}
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                with open(f"/proc/{d}/stat") as f:
                    parent = int(f.read().rsplit(")", 1)[1].split()[1])
                kids.setdefault(parent, []).append(int(d))
            except OSError:
                pass
    pss = big = 0
    for p in _children(root, kids):
        try:
            with open(f"/proc/{p}/smaps_rollup") as f:
                for line in f:
                    if line.startswith("Rss:"):
                        big = max(big, int(line.split()[1]))
                    elif line.startswith("Pss:"):
                        pss += int(line.split()[1])
        except OSError:
            pass
    return pss, big


COMPARE_ONLY = """
import json, os, sys
from lunarnav.scenario import load_scenario
from validation.harness import compare_campaign
out = sys.argv[1]
with open(os.path.join(out, "mc", "manifest.json")) as fh:
    man = json.load(fh)
scenario = load_scenario(os.path.join(out, "mc", "scenario.toml"))
_, summary, _ = compare_campaign(scenario, out, man["root_seed"], man["t_end"])
print(json.dumps(summary))
"""


def folder_bytes(path):
    return sum(os.path.getsize(os.path.join(d, f)) for d, _, fs in os.walk(path) for f in fs)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=1000)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--scenario", default="high")
    ap.add_argument("--keep", metavar="DIR", help="write the campaign here and keep it (a "
                    "finished campaign there is resumed: the comparison alone is measured)")
    ap.add_argument("--compare-only", action="store_true", help="measure only the "
                    "comparison and report of the finished campaign in --keep DIR (even one "
                    "flown by other code: validation.harness.compare_campaign reads it as "
                    "it is), not the campaign")
    ap.add_argument("--timeline", metavar="CSV", help="write every sample (elapsed s, PSS "
                    "MB, largest RSS MB) here, to see which phase peaks")
    args = ap.parse_args()
    if args.compare_only and not args.keep:
        ap.error("--compare-only needs --keep DIR (a finished campaign)")
    if args.compare_only and not os.path.exists(os.path.join(args.keep, "mc", "manifest.json")):
        ap.error(f"--compare-only: {args.keep} holds no campaign ({args.keep}/mc/manifest.json "
                 "is missing)")
    out = args.keep or tempfile.mkdtemp(prefix="bench-memory-")
    cmd = [sys.executable, "-m", "lunarnav", "validate", "--scenario", args.scenario,
           "--runs", str(args.runs), "--seed", str(args.seed), "--out", out, "--no-progress",
           "--json"]
    if args.compare_only:
        cmd = [sys.executable, "-c", COMPARE_ONLY, out]
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True)
    peak_pss = peak_rss = 0
    samples = []
    while proc.poll() is None:
        pss, rss = tree_memory(proc.pid)
        peak_pss, peak_rss = max(peak_pss, pss), max(peak_rss, rss)
        samples.append((time.perf_counter() - t0, pss / 1024, rss / 1024))
        time.sleep(0.25)
    if args.timeline:
        with open(args.timeline, "w") as f:
            f.write("elapsed_s,pss_mb,largest_rss_mb\n")
            f.writelines(f"{t:.2f},{p:.1f},{r:.1f}\n" for t, p, r in samples)
    wall = time.perf_counter() - t0
    stdout = proc.stdout.read()
    if proc.returncode not in (0, 1):
        sys.exit(f"validate exited {proc.returncode}")
    verdict = json.loads(stdout)["verdict"]
    disk = folder_bytes(os.path.join(out, "mc"))
    per_run = sum(folder_bytes(os.path.join(out, "mc", d)) for d in ("results", "runs"))
    per_1000 = disk - per_run + per_run / args.runs * 1000  # fixed files (nominal...) once
    what = "comparison of the campaign in " + out if args.compare_only else "lunarnav validate"
    print(f"{what}, {args.scenario}, {args.runs} full runs: {wall:.1f} s wall, "
          f"verdict {verdict}")
    print(f"  peak memory of the command (PSS summed over its processes): {peak_pss / 1024:.0f} "
          f"MB; ratio to the 1 GB target: {peak_pss / 1024 / 1000:.2f}")
    print(f"  largest single process (RSS): {peak_rss / 1024:.0f} MB")
    print(f"  campaign on disk: {disk / 1e9:.3f} GB, {per_1000 / 1e9:.3f} GB per 1000 runs; "
          f"ratio to the 1.2 GB target: {per_1000 / 1.2e9:.2f}")
    if not args.keep:
        import shutil

        shutil.rmtree(out, ignore_errors=True)


if __name__ == "__main__":
    main()
