"""Wall time of importing a 5000-sample trajectory with its checks (prints; not a timed test).

    python benchmarks/bench_import.py            # best of 3
    python benchmarks/bench_import.py --repeat 5

The trajectory: the last 5000 samples (500 s) of the built high nominal, exported in the
import format (from 52 s before PDI to touchdown, attitude included, events in the
sidecar). Figures printed, each with its ratio to the 2 s target:

* :func:`trajectory.importer.import_trajectory`: reading the CSV, the column, value, unit,
  vehicle and touchdown checks, the dynamical-consistency flight of every interval, the
  events and the nominal record;
* the same plus writing the import folder (:func:`trajectory.importer.write_import`:
  ``nominal.csv``, ``scenario.toml``, ``import.json``);
* ``lunarnav trajectory import`` once, as a new process (for information: it adds the
  start-up of Python, numpy, pandas, numba and matplotlib and the altitude-range plot).

Numba kernels are compiled (or loaded from the cache) by a first import before the clock
starts.
"""

import argparse
import os
import sys
import tempfile
import time

TARGET_S = 2.0
SAMPLES = 5000


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3, help="repetitions (best is reported)")
    args = ap.parse_args(argv)
    sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
    import pandas as pd

    from lunarnav.scenario import load_scenario
    from trajectory import importer as imp
    from trajectory.design import build_nominal

    sc = load_scenario("high")
    with tempfile.TemporaryDirectory() as tmp:
        full = os.path.join(tmp, "full.csv")
        imp.export_trajectory(build_nominal(sc), full)
        frame = pd.read_csv(full).iloc[-SAMPLES:]
        path = os.path.join(tmp, "lander.csv")
        frame.to_csv(path, index=False, float_format="%.17g")
        events, site = imp.read_events_file(full + ".events.toml")
        keep = {k: v for k, v in events.items() if k not in ("deorbit", "deorbit_end")}
        with open(path + ".events.toml", "w") as fh:
            fh.write("\n".join(f"{k} = {v!r}" for k, v in keep.items()) + "\n")
        imp.import_trajectory(path, sc)  # compile / load the kernels
        best_imp = best_all = float("inf")
        for k in range(args.repeat):
            t0 = time.perf_counter()
            res = imp.import_trajectory(path, sc)
            t1 = time.perf_counter()
            imp.write_import(res, os.path.join(tmp, f"out{k}"), "high")
            t2 = time.perf_counter()
            best_imp = min(best_imp, t1 - t0)
            best_all = min(best_all, t2 - t0)
        import subprocess

        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-m", "lunarnav", "trajectory", "import", path,
                        "--scenario", "high", "--out", os.path.join(tmp, "cli")], check=True,
                       stdout=subprocess.DEVNULL)
        cli = time.perf_counter() - t0
    print(f"import of {SAMPLES} samples ({res.report['rows']} rows, events derived: "
          f"{len(res.report['derived_events'])}), best of {args.repeat}:")
    print(f"  import and checks           {best_imp:6.3f} s   ratio to the {TARGET_S:g} s target "
          f"{best_imp / TARGET_S:.2f}")
    print(f"  plus writing the folder     {best_all:6.3f} s   ratio {best_all / TARGET_S:.2f}")
    print(f"  the command line, once      {cli:6.3f} s   (start-up, imports and the plot included)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
