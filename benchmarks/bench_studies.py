"""Wall time of the parallel LinCov studies (prints; not a timed test).

    python benchmarks/bench_studies.py                   # all three on 2 workers
    python benchmarks/bench_studies.py --workers 1       # the same, serially
    python benchmarks/bench_studies.py --only sweep      # one of sweep, sensor-config, trn

Figures printed, each with its ratio to the target:

* ``lunarnav sweep``: 10 combinations (altimeter ceiling 2, 5, 10, 20, 40 km x LOW / HIGH
  initial errors, high trajectory), CSV, Parquet and plots included; target 10 s;
* ``lunarnav study sensor-config --scenario high``, outputs included; target 15 s;
* ``lunarnav study trn-requirements``: the 60-cell TRN requirement study with its budgets
  and outputs (grids, budget plots); target 12 s.

Each command runs through :func:`lunarnav_cli.main.main` with ``--workers N``. The numba
kernels and the nominal trajectories are loaded before the clock starts (the workers fork
from this process and inherit them), so the figures are those of a warm machine. Beside the
wall time: the CPU time of this process and of its workers (``cpu``), and ``cpu / wall``,
the cores the command kept busy. On a machine shared with other work the wall time grows
while the CPU time does not; the load average at the start says how busy it was.
"""

import argparse
import contextlib
import io
import os
import resource
import sys
import tempfile
import time

for _name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_name, "1")

SWEEP = ["--vary", "sensors.altimeter.max_altitude_km=2,5,10,20,40",
         "--vary", "initial_error.set=low,high"]
CASES = {
    "sweep": (["sweep", "--scenario", "high", *SWEEP], 10.0),
    "sensor-config": (["study", "sensor-config", "--scenario", "high"], 15.0),
    "trn": (["study", "trn-requirements"], 12.0),
}


def warm_up():
    """Load every kernel the studies use and build both nominals (one LinCov run, one TRN
    cell)."""
    from lincov import studies
    from lincov.trn_study import TrajectoryStudy
    from lunarnav.scenario import load_scenario
    from trajectory.design import build_nominal

    studies.run(load_scenario("high"))
    build_nominal(load_scenario("low"))
    ts = TrajectoryStudy("high", regions=("I",), budget=True)
    ts.budget(ts.solve("position", "I", "start"))


def _cpu_s():
    """CPU time (s) of this process and of its finished child processes."""
    own = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def time_command(argv, out):
    """(wall, cpu) seconds of one command, its stdout discarded; raises on a non-zero exit."""
    from lunarnav_cli.main import main

    c0, t0 = _cpu_s(), time.perf_counter()
    with contextlib.redirect_stdout(io.StringIO()):
        code = main(argv + ["--out", out])
    wall, cpu = time.perf_counter() - t0, _cpu_s() - c0
    if code != 0:
        raise SystemExit(f"{' '.join(argv)}: exit code {code}")
    return wall, cpu


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--only", choices=tuple(CASES), action="append", default=None)
    args = ap.parse_args(argv)
    warm_up()
    print(f"workers={args.workers} (this machine: {os.cpu_count()} cores, load average "
          f"{os.getloadavg()[0]:.2f} at the start)")
    for name in args.only or CASES:
        cmd, target = CASES[name]
        with tempfile.TemporaryDirectory() as tmp:
            wall, cpu = time_command(cmd + ["--workers", str(args.workers)], tmp)
        print(f"  {name:<14} {wall:7.2f} s   ratio to {target:.0f} s: {wall / target:.3f}   "
              f"cpu {cpu:7.2f} s, cpu / wall {cpu / wall:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
