"""LinCov performance figures against their targets (prints; not a timed test).

    python benchmarks/bench_lincov.py                          # run, budget, CLI, campaign ratio
    python benchmarks/bench_lincov.py --campaign-seconds 159   # a measured 1000-run campaign
    python benchmarks/bench_lincov.py --campaign-runs 100      # measure 100 runs, scale to 1000
    python benchmarks/bench_lincov.py --no-study               # skip the sensor study

Figures printed (after numba compilation; best of ``--repeat`` runs, wall and CPU time):

* one full high-trajectory run (deorbit to landing, 0.5 Hz measurements) and its ratio
  to the 0.6 s target;
* the full error budget (``run_lincov(sc, budget=True)``, every source of
  :data:`lincov.engine.SOURCES`) and its ratio to the 1.2 s target;
* the ``runtime_s`` that ``lunarnav lincov --scenario high --json`` reports (the engine's
  own time, kernels loaded first), best of ``--repeat`` commands, unless ``--no-cli``;
* the ratio of a 1000-run Monte Carlo campaign's wall time to one LinCov run (target at
  least 200): the campaign time is given (``--campaign-seconds``; by default the 159 s of
  ``python benchmarks/bench_mc.py --campaign 1000`` with 2 workers on the project's
  machine) or measured here on ``--campaign-runs N`` runs of ``lunarnav mc`` and scaled
  linearly to 1000 (the output says which);
* the peak resident memory of a fresh process that builds the nominal and runs the
  budget (``VmHWM``, else ``resource.getrusage``), ratio to the 500 MB target;
* the sensor-configuration study (:func:`lincov.studies.sensor_config_study`) against
  its 30 s target, when that function exists (``--no-study`` skips it).

The nominal trajectory is built once, outside the timings (``run_lincov(nominal=...)``).
"""

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

# one BLAS thread: the kernels are serial and small, extra threads only contend
for _name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_name, "1")

TARGET_RUN_S = 0.6
TARGET_BUDGET_S = 1.2
TARGET_CAMPAIGN_RATIO = 200.0
#: 1000-run campaign of ``python benchmarks/bench_mc.py --campaign 1000`` (2 workers) on the
#: project's machine
REFERENCE_CAMPAIGN_S = 159.0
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
    """(best wall s, best CPU s, last result) of ``repeat`` calls."""
    times, cpu = [], []
    out = None
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        out = fn()
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return min(times), min(cpu), out


def _ratio_line(label, value, target, unit, cpu=None):
    extra = f"; CPU {cpu:.3f} {unit}" if cpu is not None else ""
    print(f"{label}: {value:.3f} {unit} (target {target:g} {unit}; ratio {value / target:.2f}"
          f"{extra})")


def _cli_runtime(repeat, env):
    """Best ``runtime_s`` of ``lunarnav lincov --scenario high --json`` over ``repeat``."""
    best = None
    with tempfile.TemporaryDirectory(prefix="bench-lincov-") as d:
        for _ in range(repeat):
            out = subprocess.run([sys.executable, "-m", "lunarnav_cli.main", "lincov",
                                  "--scenario", "high", "--json", "--out", d],
                                 capture_output=True, text=True, env=env, check=False)
            if out.returncode != 0:
                print(f"lunarnav lincov failed:\n{out.stderr[-2000:]}")
                return None
            rt = json.loads(out.stdout)["runtime_s"]
            best = rt if best is None else min(best, rt)
    return best


def _campaign_seconds(args, env):
    """(1000-run campaign s, how it was obtained)."""
    if args.campaign_runs:
        n = args.campaign_runs
        with tempfile.TemporaryDirectory(prefix="bench-lincov-mc-") as d:
            t0 = time.perf_counter()
            out = subprocess.run([sys.executable, "-m", "lunarnav_cli.main", "mc", "--scenario",
                                  "high", "--runs", str(n), "--seed", "7", "--out",
                                  os.path.join(d, "c"), "--json", "--no-progress"],
                                 capture_output=True, text=True, env=env, check=False)
            wall = time.perf_counter() - t0
        if out.returncode != 0:
            print(f"lunarnav mc failed:\n{out.stderr[-2000:]}")
            return None, ""
        return wall * 1000.0 / n, (f"measured here: {n} runs of lunarnav mc in {wall:.1f} s "
                                   f"on {os.cpu_count()} cores, scaled linearly to 1000")
    if args.campaign_seconds is not None:
        return args.campaign_seconds, "given (--campaign-seconds)"
    return REFERENCE_CAMPAIGN_S, ("reference figure of bench_mc.py --campaign 1000 on the "
                                  "project's machine, not measured in this run")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3, help="timed repetitions (best is shown)")
    ap.add_argument("--campaign-seconds", type=float, default=None, metavar="S",
                    help="wall time of a measured 1000-run Monte Carlo campaign (s)")
    ap.add_argument("--campaign-runs", type=int, default=0, metavar="N",
                    help="measure an N-run lunarnav mc campaign and scale it to 1000 runs")
    ap.add_argument("--no-cli", action="store_true", help="skip the lunarnav lincov figure")
    ap.add_argument("--no-memory", action="store_true", help="skip the peak-memory figure")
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
    run_lincov(sc, nominal=nom)
    print(f"first runs (compilation or cache load): {time.perf_counter() - t0:.2f} s")
    print(f"load average: {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")

    t_run, c_run, res = _best(lambda: run_lincov(sc, nominal=nom), args.repeat)
    _ratio_line(f"one full run ({res.n_steps} steps, {res.n_updates} updates)", t_run,
                TARGET_RUN_S, "s", c_run)
    t_bud, c_bud, res_b = _best(lambda: run_lincov(sc, nominal=nom, budget=True), args.repeat)
    _ratio_line(f"full error budget ({len(res_b.budget)} sources)", t_bud, TARGET_BUDGET_S, "s",
                c_bud)

    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([os.getcwd(), env.get("PYTHONPATH", "")])
    if not args.no_cli:
        rt = _cli_runtime(args.repeat, env)
        if rt is not None:
            _ratio_line("lunarnav lincov --json runtime_s (the engine's time)", rt,
                        TARGET_RUN_S, "s")
    camp, how = _campaign_seconds(args, env)
    if camp is not None:
        ratio = camp / t_run
        print(f"1000-run Monte Carlo campaign / one LinCov run: {camp:.1f} s / {t_run:.3f} s = "
              f"{ratio:.0f} (target at least {TARGET_CAMPAIGN_RATIO:g}; ratio "
              f"{ratio / TARGET_CAMPAIGN_RATIO:.2f}); campaign time {how}")

    if not args.no_memory:
        out = subprocess.run([sys.executable, "-c", _MEMORY_CHILD], capture_output=True,
                             text=True, env=env, check=False)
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
