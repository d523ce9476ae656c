"""Wall time of the 60-cell TRN requirement study (prints; not a timed test).

    python benchmarks/bench_trn_study.py               # the study, budgets included
    python benchmarks/bench_trn_study.py --outputs     # plus the CSV/Markdown/PNG outputs
    python benchmarks/bench_trn_study.py --workers 2   # one process per trajectory

Figures printed:

* the wall time of :func:`lincov.trn_study.run_study` over both trajectories, both TRN
  types, five regions and three schedules (60 cells), and its ratio to the 60 s target;
* the split: shared passes (nominal, plans, one deorbit-to-region-start pass per
  trajectory with the budget groups), root finding, budgets of the feasible 10 s cells;
* LinCov evaluations (trials) in total and per cell, and the mean cost of one trial;
* with ``--outputs``: the time to write the grids, the PNG table and the budget plots.

Numba kernels are compiled (or loaded from the cache) before the clock starts.
"""

import argparse
import os
import sys
import tempfile
import time

for _name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_name, "1")

TARGET_S = 60.0


def warm_up():
    """Compile or load every kernel the study uses (one small cell)."""
    from lincov.trn_study import TrajectoryStudy

    ts = TrajectoryStudy("high", regions=("I",), budget=True)
    res = ts.solve("position", "I", "start")
    ts.budget(res)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--outputs", action="store_true", help="also time write_outputs")
    args = ap.parse_args(argv)
    from lincov.trn_study import run_study, write_outputs

    warm_up()
    t0 = time.perf_counter()
    study = run_study(budgets=True, workers=args.workers)
    wall = time.perf_counter() - t0
    n = len(study.results)
    evals = sum(len(r.evaluations) for r in study.results)
    feas = sum(r.feasible for r in study.results)
    print(f"TRN requirement study: {n} cells ({feas} feasible), workers={args.workers}")
    print(f"  wall time          {wall:7.2f} s   "
          f"ratio to {TARGET_S:.0f} s: {wall / TARGET_S:.3f}")
    print(f"  shared passes      {study.setup_s:7.2f} s   (summed over trajectories)")
    print(f"  root finding       {study.solve_s:7.2f} s   {evals} trials, "
          f"{evals / n:.2f} per cell, {1e3 * study.solve_s / max(evals, 1):.1f} ms per trial")
    print(f"  budgets            {study.budget_s:7.2f} s   "
          f"({len(study.budgets)} feasible 10 s cells)")
    if args.outputs:
        with tempfile.TemporaryDirectory() as tmp:
            t1 = time.perf_counter()
            paths = write_outputs(study, tmp)
            print(f"  outputs            {time.perf_counter() - t1:7.2f} s   ({len(paths)} files)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
