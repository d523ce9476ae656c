"""External golden test of the truth dynamics: Basilisk 2.12 lunar orbits.

``tests/data/basilisk_orbits.json`` holds states propagated by Basilisk 2.12 (spacecraft hub and a
spherical-harmonics gravity effector, RK4 at 0.1 s, Moon-centred non-rotating frame with the J2 axis
along z): a 100 km circular equatorial orbit (point mass and J2, 7200 s) and a 100 x 17 km orbit
inclined 30 deg with J2 (3400 s). See ``tests/data/README.md``.

The same initial states are propagated with the project's gravity
(:func:`lunarnav.models.gravity.gravity_accel_scalars`) and integrator
(:func:`lunarnav.models.integrators.rk4_translational`) at the same step, with the file's own
constants. Tolerance: 1 mm in position at every listed time (and 1 um/s in velocity).
"""

import json
from pathlib import Path

import numpy as np
import pytest

from lunarnav.models.integrators import rk4_translational

DATA = json.loads((Path(__file__).parent / "data" / "basilisk_orbits.json").read_text())
CASES = sorted(DATA["cases"])
DT = 0.1  # s, Basilisk's step (see the file's "source")


def _propagate(case):
    """Project RK4 from the case's first state; the states at the case's listed times."""
    c = DATA["constants"]
    mu, j2, rref = c["mu"], c["J2"] if case != "pm" else 0.0, c["rref"]
    d = DATA[case]
    t = np.asarray(d["t"])
    r = np.array(d["r"][0], dtype=float)
    v = np.array(d["v"][0], dtype=float)
    steps = np.rint(t / DT).astype(int)
    assert np.allclose(steps * DT, t, rtol=0.0, atol=1e-9), "listed times are multiples of the step"
    zero = np.zeros(3)
    out_r, out_v = [r.copy()], [v.copy()]
    k = 0
    for target in steps[1:]:
        while k < target:
            r, v = rk4_translational(r, v, zero, DT, mu, j2, rref)
            k += 1
        out_r.append(r.copy())
        out_v.append(v.copy())
    return np.array(out_r), np.array(out_v)


def test_file_cases_and_constants():
    """The file is the one the docstring describes (three cases, lunar constants)."""
    assert set(CASES) == {"pm", "pm_j2", "ellipse_inc30_j2"}
    c = DATA["constants"]
    assert c["mu"] == pytest.approx(4.9028e12) and c["rref"] == pytest.approx(1738.0e3)
    assert c["J2"] == pytest.approx(2.0324e-4)


@pytest.mark.parametrize("case", CASES)
def test_project_dynamics_match_basilisk(case):
    r, v = _propagate(case)
    d = DATA[case]
    dr = np.linalg.norm(r - np.asarray(d["r"]), axis=1)
    dv = np.linalg.norm(v - np.asarray(d["v"]), axis=1)
    assert dr.max() < 1e-3, f"{case}: position differs by {dr.max():.3e} m (times {d['t']})"
    assert dv.max() < 1e-6, f"{case}: velocity differs by {dv.max():.3e} m/s"


def test_j2_case_is_distinguishable():
    """The check can fail: the point-mass model misses the J2 orbit by far more than 1 mm."""
    c = DATA["constants"]
    d = DATA["pm_j2"]
    r = np.array(d["r"][0], dtype=float)
    v = np.array(d["v"][0], dtype=float)
    for _ in range(int(round(d["t"][-1] / DT))):
        r, v = rk4_translational(r, v, np.zeros(3), DT, c["mu"], 0.0, c["rref"])
    assert np.linalg.norm(r - np.asarray(d["r"][-1])) > 1e3
