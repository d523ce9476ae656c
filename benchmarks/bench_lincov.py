"""LinCov performance figures against their targets (prints; not a timed test).

    python benchmarks/bench_lincov.py              # run, budget, peak memory, sensor study
    python benchmarks/bench_lincov.py --no-study   # skip the sensor-configuration study

Figures printed (after numba compilation; best of ``--repeat`` runs):

* one full high-trajectory run (deorbit to landing, 0.5 Hz measurements) and its ratio
  to the 1.5 s target;
* the full error budget (``run_lincov(sc, budget=True)``, every source of
  :data:`lincov.engine.SOURCES`) and its ratio to the 3 s target;
* the peak resident memory of a fresh process that builds the nominal and runs the
  budget (``VmHWM``, else ``resource.getrusage``), ratio to the 500 MB target;
* the sensor-configuration study (:func:`lincov.studies.sensor_config_study`) against
  its 30 s target, when that function exists.

The nominal trajectory is built once, outside the timings (``run_lincov(nominal=...)``).
"""

import argparse
import os
import subprocess
import sys
import time

# one BLAS thread: the kernels are serial and small, extra threads only contend
for _name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_name, "1")

TARGET_RUN_S = 1.5
TARGET_BUDGET_S = 3.0
TARGET_MEMORY_MB = 500.0
TARGET_STUDY_S = 30.0

# The peak of the child's own address space: VmHWM (Linux) is reset at exec, while
# ru_maxrss keeps the parent's peak at the fork.
_MEMORY_CHILD = """
import resource
from lunarnav.scenario import load_scenario
from lincov.engine import run_lincov
res = run_lincov(load_scenario("high"), budget=True)
peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
try:
    with open("/proc/self/status") as f:
        peak = [float(l.split()[1]) / 1024.0 for l in f if l.startswith("VmHWM:")][0]
except (OSError, IndexError):
    pass
print(peak)
"""


def _best(fn, repeat):
    times = []
    out = None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return min(times), out


def _ratio_line(label, value, target, unit):
    print(f"{label}: {value:.3f} {unit} (target {target:g} {unit}; ratio {value / target:.2f})")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3, help="timed repetitions (best is shown)")
    ap.add_argument("--no-study", action="store_true", help="skip the sensor-configuration study")
    args = ap.parse_args(argv)

    from lincov.engine import run_lincov
    from lunarnav.scenario import load_scenario
    from trajectory.design import build_nominal

    sc = load_scenario("high")
    t0 = time.perf_counter()
    nom = build_nominal(sc)
    print(f"nominal trajectory: {time.perf_counter() - t0:.2f} s (not in the timings below)")
    t0 = time.perf_counter()
    run_lincov(sc, nominal=nom, budget=True)
    print(f"first budget run (compilation or cache load): {time.perf_counter() - t0:.2f} s")

    t_run, res = _best(lambda: run_lincov(sc, nominal=nom), args.repeat)
    _ratio_line(f"one full run ({res.n_steps} steps, {res.n_updates} updates)", t_run,
                TARGET_RUN_S, "s")
    t_bud, res_b = _best(lambda: run_lincov(sc, nominal=nom, budget=True), args.repeat)
    _ratio_line(f"full error budget ({len(res_b.budget)} sources)", t_bud, TARGET_BUDGET_S, "s")

    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([os.getcwd(), env.get("PYTHONPATH", "")])
    out = subprocess.run([sys.executable, "-c", _MEMORY_CHILD], capture_output=True, text=True,
                         env=env, check=False)
    if out.returncode == 0:
        _ratio_line("peak memory of a budget run (fresh process, peak RSS)",
                    float(out.stdout.strip().splitlines()[-1]), TARGET_MEMORY_MB, "MB")
    else:
        print(f"peak memory: the child process failed:\n{out.stderr[-2000:]}")

    if args.no_study:
        print("sensor-configuration study: skipped (--no-study)")
        return 0
    try:
        from lincov.studies import sensor_config_study
    except ImportError:
        print("sensor-configuration study: lincov.studies.sensor_config_study not available; "
              "skipped")
        return 0
    t0 = time.perf_counter()
    frame = sensor_config_study(sc)
    _ratio_line(f"sensor-configuration study ({len(frame)} rows)", time.perf_counter() - t0,
                TARGET_STUDY_S, "s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
