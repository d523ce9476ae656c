"""Guard for structural changes: record the engines' outputs, then check they are unchanged.

    python benchmarks/structure_guard.py record /tmp/guard      # before a move
    python benchmarks/structure_guard.py check /tmp/guard       # after it

Recorded: two full Monte Carlo runs per trajectory (seed 1, runs 0 and 1, deorbit to
landing), LinCov on high and low with the error budget (every covariance history), the
60 cells of the TRN requirement study, and the comparison table of a validation on a
fixed 300-run high campaign (seed 11). ``check`` recomputes everything and prints, per
item, "identical" or the largest relative difference (round-off must stay <= 1e-12);
it exits 1 when any item differs by more than that.
"""

import argparse
import json
import os
import sys
import tempfile
import time

import numpy as np

TOL = 1e-12


def _mc(name):
    from lunarnav.scenario import load_scenario
    from truth_sim.simulator import prepare, simulate_run

    setup = prepare(load_scenario(name))
    out = {}
    for k in (0, 1):
        res = simulate_run(setup, k, 1)
        assert res.ok, res.error
        out[f"mc_{name}_{k}"] = res.table
    return out


def _lincov(name):
    from lincov import run_lincov
    from lunarnav.scenario import load_scenario

    res = run_lincov(load_scenario(name), budget=True)
    out = {f"lincov_{name}_{w}": getattr(res, w) for w in ("t", "nav_error", "dispersion",
                                                           "onboard")}
    for src, cov in sorted(res.budget.items()):
        out[f"lincov_{name}_budget_{src}"] = cov
    for src, cov in sorted(res.budget_dispersion.items()):
        out[f"lincov_{name}_budget_dispersion_{src}"] = cov
    return out


def _trn():
    from lincov import trn_study as ts

    study = ts.run_study()
    rows = study.to_json()["cells"]
    values = []
    for row in rows:
        values.extend(float(v) for k, v in sorted(row.items())
                      if isinstance(v, (int, float)) and not isinstance(v, bool) and k != "wall_s")
    return {"trn_cells": np.array(values)}


def _validation():
    import pandas as pd

    from lunarnav.scenario import load_scenario
    from validation.executors import LocalProcessExecutor
    from validation.harness import validate

    with tempfile.TemporaryDirectory(prefix="guard-") as d:
        with LocalProcessExecutor() as ex:
            validate(load_scenario("high"), d, 300, 11, executor=ex, progress=False)
        frame = pd.read_csv(os.path.join(d, "comparisons.csv"), low_memory=False)
    num = frame.select_dtypes(include=[np.number])
    return {"validation_comparisons": num.to_numpy(dtype=float)}


def compute():
    out = {}
    for step, fn in (("Monte Carlo", lambda: {**_mc("high"), **_mc("low")}),
                     ("LinCov", lambda: {**_lincov("high"), **_lincov("low")}),
                     ("TRN study", _trn), ("validation (300 runs)", _validation)):
        t0 = time.perf_counter()
        out.update(fn())
        print(f"{step}: {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    return out


def _rel(a, b):
    a, b = np.asarray(a, float), np.asarray(b, float)
    if a.shape != b.shape:
        return np.inf
    same = (a == b) | (np.isnan(a) & np.isnan(b))
    if same.all():
        return 0.0
    scale = np.maximum(np.max(np.abs(b[np.isfinite(b)]), initial=0.0), 1e-300)
    d = np.abs(a - b)[~same]
    return float(np.max(d) / scale) if np.all(np.isfinite(d)) else np.inf


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("action", choices=("record", "check"))
    ap.add_argument("folder")
    a = ap.parse_args(argv)
    path = os.path.join(a.folder, "guard.npz")
    values = compute()
    if a.action == "record":
        os.makedirs(a.folder, exist_ok=True)
        np.savez_compressed(path, **values)
        from lunarnav.provenance import code_hash

        with open(os.path.join(a.folder, "guard.json"), "w") as fh:
            json.dump({"code_hash": code_hash(), "items": sorted(values)}, fh, indent=1)
        print(f"recorded {len(values)} items in {path}")
        return 0
    ref = np.load(path)
    worst, same = 0.0, 0
    keys = sorted(set(ref.files) | set(values))
    for key in keys:
        if key not in ref.files or key not in values:
            print(f"{key}: missing on one side")
            worst = np.inf
            continue
        r = _rel(values[key], ref[key])
        worst = max(worst, r)
        if r == 0.0:
            same += 1
        else:
            print(f"{key}: max relative difference {r:.3e}")
    print(f"{same} of {len(keys)} items bit-identical; worst relative difference {worst:.3e} "
          f"(tolerance {TOL:g})")
    return 0 if worst <= TOL else 1


if __name__ == "__main__":
    sys.exit(main())
