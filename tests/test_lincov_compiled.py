"""LinCov's compiled loop and batched model against the interval-at-a-time path.

* :func:`lincov.engine.propagate_covariances` runs its intervals in compiled code when no
  hook is given; a hook (``on_tick``) sends it down the interval-at-a-time Python loop.
  Both must give the same bits, without and with the full budget.
* :meth:`lincov.model.LinearModel.steps` and ``measurement_stack`` (batched) against the
  per-interval inputs computed one interval at a time here (:func:`_mean_thrust`,
  :func:`_mean_torque`, :func:`_markov_rates`) and
  :meth:`~lincov.model.LinearModel.measurement`.
* The outputs of a full high run with the budget against values stored before the loop
  was compiled (``tests/data/lincov_reference_high.npz``, recorded from commit bf797e3 by
  :func:`_record`): round-off only, :data:`TOL` of the largest value of each total
  history (a source's contribution is measured on its total's scale: the actuators'
  share of the navigation error is zero but for round-off, 1e-7 m^2 of 8e6).
"""

import math
import os

import numpy as np
import pytest

from flight_sw.schedule import STARCAM
from lincov import loop
from lincov.engine import (SOURCES, Reuse, Trial, prepare, propagate_covariances, run_lincov,
                           source_masks)
from lincov.model import nav_full_on
from lincov.parallel import default_workers
from lunarnav.states import TRUTH
from lincov.model import N_PARAM, _assemble_step
from lunarnav.constants import OMEGA_MOON
from lunarnav.frames import relative_speed
from lunarnav.models.markov import distance_rate
from lunarnav.scenario import load_scenario
from trajectory.design import build_nominal

_REF = os.path.join(os.path.dirname(__file__), "data", "lincov_reference_high.npz")
#: Round-off since bf797e3: the kernels sum in other orders and the discretization scales
#: each block of the dynamics on its own (measured 2.1e-12 on the plain navigation error)
TOL = 1e-11


@pytest.fixture(scope="module")
def high_setup():
    sc = load_scenario("high")
    return prepare(sc, build_nominal(sc))


def _rows(model, t0, t1):
    nom = model.nominal
    k0 = nom.index(t0 + 1e-9)
    return k0, max(k0 + 1, nom.index(t1 - 1e-9) + 1)


def _mean_thrust(model, t0, t1):
    """Mean nominal thrust acceleration (inertial) over [t0, t1) from the ZOH record."""
    k0, k1 = _rows(model, t0, t1)
    return model.nominal.a_thrust_i[k0:k1].mean(axis=0)


def _mean_torque(model, t0, t1):
    """Mean nominal torque feed-forward (N m, body) over [t0, t1) from the record."""
    k0, k1 = _rows(model, t0, t1)
    torque = model.nominal.torque_feedforward(model.arrays.inertia)
    return torque[k0:k1].mean(axis=0)


def _markov_rates(model, which, st):
    """(lam (69,), var (69,)) of the parameter + environment states at one nominal state."""
    side = model.arrays.side(which)
    lam = model._base_rates[which].copy()
    lam[model.terrain_k] = -distance_rate(side.terrain_d,
                                          relative_speed(st.r_i, st.v_i, OMEGA_MOON))
    v = st.v_i
    lam[lam.size - side.env_rate.size:] = -math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]) \
        * side.env_rate
    return lam, side.var


def _hook(*_):
    """An ``on_tick`` that does nothing: the loop runs one interval at a time in Python."""


def _assert_same(a, b):
    for key in ("nav_error", "dispersion", "onboard", "lvlh", "ticks"):
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)
    assert a["n_steps"] == b["n_steps"] and a["n_updates"] == b["n_updates"]
    for x, y in zip(a["state"][:3], b["state"][:3]):
        np.testing.assert_array_equal(x, y)
    assert set(a["state"][3]) == set(b["state"][3])
    for k in a["state"][3]:
        np.testing.assert_array_equal(a["state"][3][k], b["state"][3][k], err_msg=k)


def test_compiled_loop_equals_python_loop(high_setup):
    _, sched, model, ticks = high_setup
    fast = propagate_covariances(model, sched, ticks, check_consistency=True)
    slow = propagate_covariances(model, sched, ticks, check_consistency=True, on_tick=_hook)
    _assert_same(fast, slow)
    np.testing.assert_array_equal(fast["consistency"], slow["consistency"])


def test_compiled_budget_loop_equals_python_loop(high_setup):
    _, sched, model, ticks = high_setup
    masks = source_masks(model, tuple(SOURCES))
    fast = propagate_covariances(model, sched, ticks, masks)
    slow = propagate_covariances(model, sched, ticks, masks, on_tick=_hook)
    _assert_same(fast, slow)
    for what in ("budget", "budget_dispersion"):
        for k in SOURCES:
            np.testing.assert_array_equal(fast[what][k], slow[what][k], err_msg=f"{what} {k}")


def test_compiled_loop_stops_and_restarts(high_setup):
    """A stop tick inside a chunk and a restart from its state, across the map reset."""
    _, sched, model, ticks = high_setup
    (reset,) = model.resets
    i = int(np.searchsorted(ticks, reset))
    stop = int(ticks[i - 3])
    whole = propagate_covariances(model, sched, ticks, outputs=False)
    first = propagate_covariances(model, sched, ticks, stop_tick=stop)
    rest = propagate_covariances(model, sched, ticks, start=first["state"], outputs=False)
    slow = propagate_covariances(model, sched, ticks, start=first["state"], outputs=False,
                                 on_tick=_hook)
    _assert_same(rest, slow)
    np.testing.assert_array_equal(rest["state"][1], whole["state"][1])
    np.testing.assert_array_equal(rest["state"][2], whole["state"][2])


def test_reuse_and_trial_run_in_the_compiled_loop(high_setup):
    """A trial's variances and noise, with intervals and measurements kept in a Reuse (the
    studies' trials), give the bits of the interval-at-a-time loop, first and second time."""
    _, sched, model, ticks = high_setup
    stop = int(sched.events["pdi"]) + 300
    k = TRUTH.index("starcam") - TRUTH["params"].start
    r = model.measurement(int(sched.meas_tick[0]), int(sched.meas_sensor[0])).r_truth
    trial = Trial(sensor=STARCAM, markov=k, var_truth=np.full(k.size, 4e-10),
                  var_filter=np.full(k.size, 9e-10), r_truth=4.0 * r, r_filter=3.0 * r)
    assert int(sched.meas_sensor[0]) == STARCAM
    reuse = Reuse()
    first = propagate_covariances(model, sched, ticks, reuse=reuse, trial=trial, stop_tick=stop)
    n_kept = len(reuse.intervals)
    again = propagate_covariances(model, sched, ticks, reuse=reuse, trial=trial, stop_tick=stop)
    slow = propagate_covariances(model, sched, ticks, trial=trial, stop_tick=stop, on_tick=_hook)
    _assert_same(first, slow)
    _assert_same(again, slow)
    assert n_kept == first["n_steps"] == len(reuse.intervals)
    plain = propagate_covariances(model, sched, ticks, reuse=reuse, stop_tick=stop)
    assert not np.array_equal(plain["nav_error"], first["nav_error"])


def test_overlapped_inputs_change_no_bit(high_setup, monkeypatch):
    """The next chunks' inputs computed on another thread (lincov.loop.overlap) or in line give
    the same run, with and without the budget; a parallel study's workers do not overlap."""
    assert loop.overlap() == (loop.OVERLAP if default_workers() > 1 else 0)
    _, sched, model, ticks = high_setup
    masks = source_masks(model, ("initial_state", "nongrav", "map", "starcam_noise"))
    runs = {}
    for threads in (0, 1):
        monkeypatch.setattr(loop, "OVERLAP", threads)
        runs[threads] = propagate_covariances(model, sched, ticks, masks)
    _assert_same(runs[0], runs[1])
    for b in masks:
        np.testing.assert_array_equal(runs[0]["budget"][b], runs[1]["budget"][b], err_msg=b)


def test_batched_steps_equal_interval_inputs(high_setup):
    """``steps`` of many intervals = :func:`_assemble_step` on the per-interval inputs."""
    _, sched, model, ticks = high_setup
    sel = np.r_[0:5, ticks.size // 2:ticks.size // 2 + 5, ticks.size - 6:ticks.size - 1]
    a, b = ticks[sel], ticks[sel + 1]
    t0, t1 = a * sched.step, b * sched.step
    s = model.steps(t0, t1, sched.accel_on[a], sched.thrusting[a])
    for k in range(sel.size):
        st = model.nominal_at(0.5 * (t0[k] + t1[k]))
        thr = bool(sched.thrusting[a[k]])
        a_i = _mean_thrust(model, t0[k], t1[k]) if thr else np.zeros(3)
        lam_h, var_h = _markov_rates(model, "filter", st)
        lam_t, _ = _markov_rates(model, "truth", st)
        ref = _assemble_step(st.q_i_l, st.r_i, st.v_i, st.omega_l, np.asarray(a_i, dtype=float),
                             _mean_torque(model, t0[k], t1[k]), nav_full_on(st), thr,
                             bool(sched.accel_on[a[k]]), -lam_h[:N_PARAM], model.step_model)
        for x, y in zip((s.f_dd, s.f_dp, s.b_w, s.fh_dd, s.fh_dp, s.sh_dd), ref):
            np.testing.assert_array_equal(x[k], y)
        np.testing.assert_array_equal(s.lam[k], np.concatenate([lam_t, lam_h]))
        np.testing.assert_array_equal(s.lam_h[k], lam_h)
        np.testing.assert_array_equal(s.var_h[k], model.tier_variances("filter", t0[k]))


def test_measurement_stack_equals_measurement(high_setup):
    _, sched, model, _ = high_setup
    codes, first = np.unique(sched.meas_sensor, return_index=True)
    assert STARCAM in codes
    # every sensor's first and last three events (the altimeter's noise bands change)
    ev = np.r_[first, np.concatenate([np.flatnonzero(sched.meas_sensor == c)[-3:] for c in codes])]
    rows, h_aug, h_nav, r_t, r_f = model.measurement_stack(sched.meas_tick[ev],
                                                           sched.meas_sensor[ev])
    for e, k in enumerate(ev):
        m = model.measurement(int(sched.meas_tick[k]), int(sched.meas_sensor[k]))
        n = m.h_aug.shape[0]
        assert rows[e] == n
        np.testing.assert_array_equal(h_aug[e, :n], m.h_aug)
        np.testing.assert_array_equal(h_nav[e, :n], m.h_nav)
        np.testing.assert_array_equal(r_t[e, :n, :n], m.r_truth)
        np.testing.assert_array_equal(r_f[e, :n, :n], m.r_filter)
        assert not np.any(h_aug[e, n:]) and not np.any(r_t[e, n:])


def _values(res_plain, res_budget, idx):
    def dg(a):
        return np.diagonal(a[idx], axis1=1, axis2=2)

    out = {"t": res_budget.t[idx], "index": idx}
    for w in ("nav_error", "dispersion", "onboard"):
        out[f"plain_{w}"] = dg(getattr(res_plain, w))
        out[f"budget_{w}"] = dg(getattr(res_budget, w))
    for k in SOURCES:
        out[f"source_{k}"] = dg(res_budget.budget[k])
        out[f"source_dispersion_{k}"] = dg(res_budget.budget_dispersion[k])
    return out


def _record(path=_REF):
    """Store the variances of a full high run (plain and full budget) every 100 outputs."""
    sc = load_scenario("high")
    plain, bud = run_lincov(sc), run_lincov(sc, budget=True)
    idx = np.unique(np.r_[np.arange(0, bud.t.size, 100), bud.t.size - 1])
    np.savez_compressed(path, **_values(plain, bud, idx))


def test_full_run_equals_stored_reference():
    ref = np.load(_REF)
    sc = load_scenario("high")
    now = _values(run_lincov(sc), run_lincov(sc, budget=True), ref["index"])
    assert sorted(now) == sorted(ref.files)
    for k in ref.files:
        total = ("budget_dispersion" if k.startswith("source_dispersion_") else
                 "budget_nav_error" if k.startswith("source_") else k)
        scale = max(float(np.max(np.abs(ref[total]))), 1e-300)
        diff = float(np.max(np.abs(now[k] - ref[k]))) / scale
        assert diff <= TOL, f"{k}: relative difference {diff:.2e}"


if __name__ == "__main__":
    _record()
    print(f"recorded {_REF}")
