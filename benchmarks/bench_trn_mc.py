"""Wall time of one Monte Carlo TRN requirement cell (prints; not a timed test).

    python benchmarks/bench_trn_mc.py                        # high/angles/V/10s, 500 runs
    python benchmarks/bench_trn_mc.py --cell high,angles,I,start --runs 500 --workers 2

Solves one cell with ``lunarnav study trn-requirements --monte-carlo`` semantics
(:func:`validation.trn_mc.run_mc_study`) in a fresh folder on ``--workers`` local
processes, and prints:

* the wall time of the whole cell (LinCov solution, the shared prefix flown once for
  every run, every trial) and its ratio to the 5-minute target;
* the prefix's share and the trials' (count, seconds each);
* for scale: one full run from deorbit and one continuation from the region's start to
  landing, in this process (best of 5).

Region III is the earliest region with feasible cells (regions IV and V cannot meet the
requirement in LinCov), so its continuation is the longest that the study flies; it is
the default. The numba kernel is loaded before the clock starts.
"""

import argparse
import os
import sys
import tempfile
import time

TARGET_S = 300.0


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cell", default="high,angles,III,10s",
                    help="trajectory,type,region,schedule (default high,angles,III,10s)")
    ap.add_argument("--runs", type=int, default=500)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args(argv)
    traj, typ, reg, sch = args.cell.split(",")

    from lincov.trn_cells import trn_overrides
    from lunarnav.scenario import load_scenario
    from truth_sim import simulator as sim
    from validation import trn_mc
    from validation.executors import LocalProcessExecutor, limit_threads

    limit_threads()
    sc = load_scenario(traj)
    cell_sc = sc.with_overrides(trn_overrides(typ, reg, sch, 1e-4 if typ == "angles" else 10.0))
    setup = sim.prepare(cell_sc)
    sim.simulate_run(setup, 0, 0)          # load the kernel
    t0 = setup.sch.trn_start_tick
    best_full = best_cont = float("inf")
    for i in range(5):
        a = time.perf_counter()
        sim.simulate_run(setup, i, 0)
        best_full = min(best_full, time.perf_counter() - a)
        point = sim.simulate_to(setup, i, 0, t0)
        a = time.perf_counter()
        sim.fly_from(setup, point)
        best_cont = min(best_cont, time.perf_counter() - a)
    print(f"load average: {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    print(f"one full run: {best_full:.3f} s; one continuation from region {reg}'s start "
          f"(t = {t0 * setup.geo.dt:.0f} s of {setup.n_run * setup.geo.dt:.0f} s): "
          f"{best_cont:.3f} s ({best_full / best_cont:.0f}x less)")

    with tempfile.TemporaryDirectory(prefix="bench-trn-mc-") as d, \
            LocalProcessExecutor(args.workers, preload=("truth_sim.preload",)) as ex:
        ex.start()
        a = time.perf_counter()
        res = trn_mc.run_mc_study(trajectories=(traj,), types=(typ,), regions=(reg,),
                                  schedules=(sch,), runs=args.runs, seed=args.seed,
                                  out_dir=os.path.join(d, "o"), executor=ex, progress=True)
        wall = time.perf_counter() - a
    (cell,) = res["cells"]
    print(f"cell {args.cell}, {args.runs} runs, {args.workers} workers: {wall:.1f} s "
          f"(target {TARGET_S:.0f} s; ratio {wall / TARGET_S:.2f})")
    n = cell.get("trials", 0)
    if n:
        rest = wall - res["prefix_s"]
        print(f"  shared prefix {res['prefix_s']:.1f} s; {n} trials and LinCov {rest:.1f} s "
              f"({rest / n:.1f} s a trial)")
        if cell["sigma_mc"] is None:
            print(f"  Monte Carlo: {cell['status']}; sigma_LinCov {cell['sigma_lincov']:.4g}, "
                  f"verdict {cell['verdict']}")
        else:
            lo, hi = cell["sigma_mc_interval"]
            print(f"  sigma_MC {cell['sigma_mc']:.4g} [{lo:.4g}, {hi:.4g}], sigma_LinCov "
                  f"{cell['sigma_lincov']:.4g}, ratio {cell['ratio']:.3f}, verdict "
                  f"{cell['verdict']}")
    else:
        print(f"  not solved: {cell['verdict']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
