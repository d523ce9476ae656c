"""The optimized LinCov kernels and loop against straightforward reference implementations.

The references below are the plain forms the fast paths replace: one Taylor series per
quantity (``_discretize_ref``), the dense structured propagation, the dense Joseph update
and one full 165 x 165 covariance per budget source (``_propagate_ref``).
"""

import numpy as np
import pytest

from lincov.engine import (SOURCES, reset_state, prepare, propagate_covariances, source_masks)
from lunarnav import covariance as cv
from lunarnav.scenario import load_scenario
from trajectory.design import build_nominal


# ---------------------------------------------------------------- reference implementations
def _discretize_ref(f_dd, f_dp, lam, s_dd, dt):
    """Phi/Gamma series, a separate Van Loan series for Q and one series per decay rate."""
    nd = f_dd.shape[0]
    phi, gam = cv.phi_gamma(f_dd, dt)
    q_dd = cv.process_noise(f_dd, s_dd, dt)
    phi_dp = np.zeros_like(f_dp)
    for j in range(f_dp.shape[1]):
        if not np.any(f_dp[:, j]):
            continue
        if lam[j] == 0.0:
            g = gam
        else:
            g = cv.phi_gamma(f_dd - lam[j] * np.eye(nd), dt)[1] * np.exp(lam[j] * dt)
        phi_dp[:, j] = g @ f_dp[:, j]
    return phi, phi_dp, np.exp(lam * dt), q_dd


def _propagate_ref(p, nd, phi_dd, phi_dp, phi_p, q_dd, q_p):
    """Structured ``Phi P Phi^T + Q`` with dense blocks (in place)."""
    pdd, pdp, ppp = p[:nd, :nd].copy(), p[:nd, nd:].copy(), p[nd:, nd:].copy()
    a_dd = phi_dd @ pdd + phi_dp @ pdp.T
    a_dp = phi_dd @ pdp + phi_dp @ ppp
    new_dd = a_dd @ phi_dd.T + a_dp @ phi_dp.T + q_dd
    p[:nd, :nd] = 0.5 * (new_dd + new_dd.T)
    p[:nd, nd:] = a_dp * phi_p
    p[nd:, :nd] = p[:nd, nd:].T
    p[nd:, nd:] = phi_p[:, None] * ppp * phi_p + np.diag(q_p)


def _joseph_ref(p, k, h, r):
    """Dense ``(I - K H) P (I - K H)^T + K R K^T`` (small matrices only)."""
    a = np.eye(p.shape[0]) - k @ h
    out = a @ p @ a.T + k @ r @ k.T
    return 0.5 * (out + out.T)


def _loop_ref(model, schedule, ticks, masks):
    """The LinCov loop in its plain form: every covariance full (165 x 165), every update
    the plain Joseph kernel, separate series for Phi, Q and each source's noise."""
    step = schedule.step
    nd, nd_nav = model.nd, model.nd_nav
    c = np.zeros((model.n_aug, model.n_aug))
    ti = model.truth_in_struct
    c[np.ix_(ti, ti)] = model.initial_truth_covariance("truth")
    p_hat = model.initial_truth_covariance("filter")[np.ix_(model.nav_in_truth,
                                                             model.nav_in_truth)].copy()
    c_src = {b: masks[b]["c0"].copy() for b in masks}
    out_pos = {int(k): i for i, k in enumerate(schedule.output_ticks)}
    se = model.sel_err
    nav_err = np.zeros((len(out_pos), se.shape[0], se.shape[0]))
    bud = {b: np.zeros_like(nav_err) for b in masks}

    def record(i):
        nav_err[i] = se @ c @ se.T
        for b in masks:
            bud[b][i] = se @ c_src[b] @ se.T

    record(out_pos[int(ticks[0])])
    m_start = np.searchsorted(schedule.meas_tick, ticks, side="left")
    m_stop = np.searchsorted(schedule.meas_tick, ticks, side="right")
    for j in range(1, ticks.size):
        a, b = int(ticks[j - 1]), int(ticks[j])
        dt = (b - a) * step
        s = model.step(a * step, b * step, bool(schedule.accel_on[a]),
                       bool(schedule.thrusting[a]))
        phi_dd, phi_dp, phi_p, q_dd = _discretize_ref(s.f_dd, s.f_dp, s.lam,
                                                      (s.b_w * s.s_w) @ s.b_w.T, dt)
        q_p = cv.markov_q(phi_p, s.var_p)
        _propagate_ref(c, nd, phi_dd, phi_dp, phi_p, q_dd, q_p)
        ph = _discretize_ref(s.fh_dd, s.fh_dp, s.lam_h, s.sh_dd, dt)
        _propagate_ref(p_hat, nd_nav, *ph, cv.markov_q(ph[2], s.var_h))
        for name, mk in masks.items():
            bw = s.b_w[:, mk["cols"]]
            qs = cv.process_noise(s.f_dd, (bw * s.s_w[mk["cols"]]) @ bw.T, dt)
            _propagate_ref(c_src[name], nd, phi_dd, phi_dp, phi_p, qs, q_p * mk["markov"])
        for rs in model.resets.get(b, ()):
            reset_state(c, rs.truth_struct, rs.var_truth)
            reset_state(c, rs.nav_struct, None)
            for name, mk in masks.items():
                own = rs.owner in mk["resets"]
                reset_state(c_src[name], rs.truth_struct, rs.var_truth if own else None)
                reset_state(c_src[name], rs.nav_struct, None)
            reset_state(p_hat, rs.nav_index, rs.var_filter)
        for e in range(m_start[j], m_stop[j]):
            sensor = int(schedule.meas_sensor[e])
            m = model.measurement(b, sensor)
            k_hat = p_hat @ m.h_nav.T @ np.linalg.inv(m.h_nav @ p_hat @ m.h_nav.T + m.r_filter)
            p_hat = cv.joseph_update(p_hat, k_hat, m.h_nav, m.r_filter)
            ell = np.zeros((model.n_aug, k_hat.shape[1]))
            ell[model.nav_in_struct] = k_hat
            c = cv.joseph_update(c, -ell, m.h_aug, m.r_truth)
            for name, mk in masks.items():
                r_s = m.r_truth if sensor in mk["sensors"] else np.zeros_like(m.r_truth)
                c_src[name] = cv.joseph_update(c_src[name], -ell, m.h_aug, r_s)
        if b in out_pos:
            record(out_pos[b])
    return nav_err, bud


def _rss3(cov, k=0):
    return 3.0 * np.sqrt(np.trace(cov[:, 3 * k:3 * k + 3, 3 * k:3 * k + 3], axis1=1, axis2=2))


# ---------------------------------------------------------------- kernels, random inputs
def _model(rng, nd=9, npar=14, scale=0.4):
    fdd = rng.normal(size=(nd, nd)) * scale
    fdd[rng.uniform(size=(nd, nd)) < 0.5] = 0.0            # sparse like the lander's F
    fdp = rng.normal(size=(nd, npar))
    fdp[:, ::3] = 0.0                                       # uncoupled Markov states
    lam = np.zeros(npar)
    lam[npar // 2:] = -rng.uniform(1e-3, 1e-2, npar - npar // 2)
    lam[-2] = -3.0                                          # a fast one: finer scaling
    g = rng.normal(size=(nd, 3))
    return fdd, fdp, lam, g @ g.T * 0.01


@pytest.mark.parametrize("dt", [0.3, 2.0, 9.0])
def test_discretize_multi_matches_reference(dt):
    rng = np.random.default_rng(11)
    fdd, fdp, lam, sdd = _model(rng)
    s2 = np.array([sdd, np.diag(rng.uniform(0, 1, fdd.shape[0])), 0.3 * sdd])
    phi, phi_dp, phi_p, q = cv.discretize_multi(fdd, fdp, lam, s2, dt)
    for k in range(3):
        ref = _discretize_ref(fdd, fdp, lam, s2[k], dt)
        for got, exp in zip((phi, phi_dp, phi_p, q[k]), ref):
            np.testing.assert_allclose(got, exp, rtol=0,
                                       atol=1e-12 * max(np.abs(exp).max(), 1e-300))
    # linear in the densities, exactly symmetric
    np.testing.assert_allclose(q[2], 0.3 * q[0], rtol=1e-13, atol=1e-13 * np.abs(q[0]).max())
    assert np.array_equal(q, np.transpose(q, (0, 2, 1)))
    # plain discretize is the one-density case
    for got, exp in zip(cv.discretize(fdd, fdp, lam, sdd, dt), (phi, phi_dp, phi_p, q[0])):
        np.testing.assert_allclose(got, exp, rtol=1e-14, atol=1e-15 * np.abs(exp).max())
    py = cv.discretize_multi.py_func(fdd, fdp, lam, s2, dt)
    for got, exp in zip(py, (phi, phi_dp, phi_p, q)):
        np.testing.assert_allclose(got, exp, rtol=0, atol=1e-12)


def test_propagate_sparse_columns_match_dense():
    rng = np.random.default_rng(12)
    nd, npar = 9, 14
    fdd, fdp, lam, sdd = _model(rng, nd, npar)
    phi_dd, phi_dp, phi_p, q_dd = cv.discretize(fdd, fdp, lam, sdd, 1.5)
    assert not np.all(np.any(phi_dp != 0, axis=0))          # some zero columns are skipped
    q_p = rng.uniform(0, 1, npar)
    a = rng.normal(size=(nd + npar,) * 2)
    p = a @ a.T
    ref = p.copy()
    _propagate_ref(ref, nd, phi_dd, phi_dp, phi_p, q_dd, q_p)
    got = p.copy()
    cv.propagate(got, nd, phi_dd, phi_dp, phi_p, q_dd, q_p)
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-12 * np.abs(ref).max())
    assert np.array_equal(got, got.T)
    got_py = p.copy()
    cv.propagate.py_func(got_py, nd, phi_dd, phi_dp, phi_p, q_dd, q_p)
    np.testing.assert_allclose(got_py, got, rtol=0, atol=1e-12 * np.abs(ref).max())


def test_joseph_update_inplace_matches_dense():
    rng = np.random.default_rng(13)
    n, m = 30, 3
    a = rng.normal(size=(n, n))
    p = a @ a.T
    k = np.zeros((n, m))
    k[12:25] = rng.normal(size=(13, m)) * 0.1               # gain on some rows only
    h = np.zeros((m, n))
    cols = rng.choice(n, 7, replace=False)
    h[:, cols] = rng.normal(size=(m, 7))
    r = np.diag(rng.uniform(0.5, 2.0, m))
    ref = _joseph_ref(p, k, h, r)
    got = p.copy()
    cv.joseph_update_inplace(got, k, h, r)
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-12 * np.abs(ref).max())
    assert np.array_equal(got, got.T)
    assert np.array_equal(got, cv.joseph_update(p, k, h, r))
    untouched = np.ones(n, dtype=bool)
    untouched[12:25] = False                                # rows and columns outside K
    assert np.array_equal(got[np.ix_(untouched, untouched)], p[np.ix_(untouched, untouched)])
    got_py = p.copy()
    cv.joseph_update_inplace.py_func(got_py, k, h, r)
    np.testing.assert_allclose(got_py, got, rtol=0, atol=1e-12 * np.abs(ref).max())


def test_psi_kernels_and_selections():
    rng = np.random.default_rng(14)
    nd, npar, kc = 9, 14, 5
    n = nd + npar
    fdd, fdp, lam, sdd = _model(rng, nd, npar)
    phi_dd, phi_dp, phi_p, _ = cv.discretize(fdd, fdp, lam, sdd, 1.0)
    psi = rng.normal(size=(n, kc))
    c0 = np.diag(rng.uniform(0.5, 2.0, kc))
    cov = psi @ c0 @ psi.T
    # propagation without noise is Phi C Phi^T
    got = psi.copy()
    cv.psi_propagate(got, nd, phi_dd, phi_dp, phi_p)
    ref = cov.copy()
    _propagate_ref(ref, nd, phi_dd, phi_dp, phi_p, np.zeros((nd, nd)), np.zeros(npar))
    np.testing.assert_allclose(got @ c0 @ got.T, ref, rtol=0, atol=1e-12 * np.abs(ref).max())
    got_py = psi.copy()
    cv.psi_propagate.py_func(got_py, nd, phi_dd, phi_dp, phi_p)
    np.testing.assert_allclose(got_py, got, rtol=0, atol=1e-12)
    # an update without measurement noise is (I - K H) C (I - K H)^T
    k = rng.normal(size=(n, 2)) * 0.1
    h = rng.normal(size=(2, n))
    up = psi.copy()
    cv.psi_update(up, k, h)
    ref = _joseph_ref(cov, k, h, np.zeros((2, 2)))
    np.testing.assert_allclose(up @ c0 @ up.T, ref, rtol=0, atol=1e-12 * np.abs(ref).max())
    up_py = psi.copy()
    cv.psi_update.py_func(up_py, k, h)
    np.testing.assert_allclose(up_py, up, rtol=0, atol=1e-12)
    # selections
    sel = np.zeros((4, n))
    sel[:, [1, 4, 12]] = rng.normal(size=(4, 3))
    cols = np.array([1, 4, 12], dtype=np.int64)
    ss = np.ascontiguousarray(sel[:, cols])
    np.testing.assert_allclose(cv.select_quadratic(cov, cols, ss), sel @ cov @ sel.T, rtol=1e-12,
                               atol=1e-12 * np.abs(cov).max())
    np.testing.assert_allclose(cv.select_quadratic.py_func(cov, cols, ss),
                               cv.select_quadratic(cov, cols, ss), rtol=1e-14, atol=1e-14)
    ptr, ind, val = cv.csr_rows(sel)
    np.testing.assert_allclose(cv.select_sparse(cov, ptr, ind, val), sel @ cov @ sel.T,
                               rtol=1e-12, atol=1e-12 * np.abs(cov).max())
    np.testing.assert_allclose(cv.select_sparse.py_func(cov, ptr, ind, val),
                               cv.select_sparse(cov, ptr, ind, val), rtol=1e-14, atol=1e-14)
    c0b = np.zeros((kc, kc))
    c0b[:2, :2] = c0[:2, :2]
    c0b[2:, 2:] = c0[2:, 2:]
    ranges = np.array([[0, 2], [2, kc], [kc, kc]], dtype=np.int64)
    blocks = cv.select_blocks(psi, cols, ss, c0b, ranges)
    for g, (a0, a1) in enumerate(ranges):
        p_g = psi[:, a0:a1]
        exp = sel @ p_g @ c0b[a0:a1, a0:a1] @ p_g.T @ sel.T
        np.testing.assert_allclose(blocks[g], exp, rtol=1e-12, atol=1e-12 * np.abs(cov).max())
    np.testing.assert_allclose(cv.select_blocks.py_func(psi, cols, ss, c0b, ranges), blocks,
                               rtol=1e-14, atol=1e-14)
    # densities of column groups
    b = rng.normal(size=(nd, 6))
    s = rng.uniform(0.1, 1.0, 6)
    group = np.array([0, 0, 1, -1, 1, 2], dtype=np.int64)
    dens = cv.density_stack(b, s, group, 3)
    for g in range(3):
        c = group == g
        np.testing.assert_allclose(dens[g], (b[:, c] * s[c]) @ b[:, c].T, rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(cv.density_stack.py_func(b, s, group, 3), dens, rtol=1e-14,
                               atol=1e-15)


def test_stack_kernels_on_active_sets():
    """Covariances kept on active sets equal the full ones, and a step or update that
    would leave the set is refused (flagged) without touching the source."""
    rng = np.random.default_rng(15)
    nd, npar = 6, 10
    n = nd + npar
    fdd, fdp, lam, sdd = _model(rng, nd, npar)
    fdp[:, 7] = 0.0
    phi_dd, phi_dp, phi_p, q_dd = cv.discretize(fdd, fdp, lam, sdd, 1.0)
    q_p = rng.uniform(0.1, 1.0, npar)
    # source 0: dynamic + Markov {1, 4}; source 1: Markov {7} only (uncoupled); source 2: none
    sets = [np.concatenate([np.arange(nd), nd + np.array([1, 4])]), np.array([nd + 7]),
            np.zeros(0, dtype=np.int64)]
    full = []
    cs = np.zeros((3, n, n))
    idx = np.zeros((3, n), dtype=np.int64)
    na = np.zeros(3, dtype=np.int64)
    pos = -np.ones((3, n), dtype=np.int64)
    pmask = np.zeros((3, npar))
    pmask[0, [1, 4]] = 1.0
    pmask[1, 7] = 1.0
    for s, a in enumerate(sets):
        x = rng.normal(size=(a.size, a.size))
        c = np.zeros((n, n))
        c[np.ix_(a, a)] = x @ x.T
        full.append(c)
        cs[s, :a.size, :a.size] = x @ x.T
        idx[s, :a.size] = a
        na[s] = a.size
        pos[s, a] = np.arange(a.size)
    qsel = np.array([0, -1, -1], dtype=np.int64)
    flags = np.zeros(3, dtype=np.int8)
    todo = np.ones(3, dtype=np.bool_)
    args = (nd, phi_dd, phi_dp, phi_p, q_dd[None].copy(), qsel, q_p, pmask, flags)
    cs_py = cs.copy()
    cv.propagate_stack(cs, idx, na, pos, todo, *args)
    assert not flags.any()
    cv.propagate_stack.py_func(cs_py, idx, na, pos, todo, *args)
    np.testing.assert_allclose(cs_py, cs, rtol=0, atol=1e-12 * np.abs(cs).max())
    for s, a in enumerate(sets):
        ref = full[s].copy()
        _propagate_ref(ref, nd, phi_dd, phi_dp, phi_p, q_dd if qsel[s] >= 0 else 0 * q_dd,
                       q_p * pmask[s])
        got = np.zeros((n, n))
        got[np.ix_(a, a)] = cs[s, :a.size, :a.size]
        np.testing.assert_allclose(got, ref, rtol=0, atol=1e-12 * max(np.abs(ref).max(), 1.0))
        full[s] = ref
    # driving noise on a Markov state outside the set: flagged, left untouched
    pmask2 = pmask.copy()
    pmask2[2, 3] = 1.0
    before = cs.copy()
    cv.propagate_stack(cs, idx, na, pos, np.array([False, False, True]), nd, phi_dd, phi_dp,
                       phi_p, q_dd[None].copy(), qsel, q_p, pmask2, flags)
    assert list(flags) == [0, 0, 1]
    assert np.array_equal(cs, before)
    # updates: a gain on rows outside a set that the measurement reaches is flagged
    m = 2
    k = np.zeros((n, m))
    k[:nd] = rng.normal(size=(nd, m)) * 0.1
    k[nd + 4] = rng.normal(size=m) * 0.1
    h = np.zeros((m, n))
    h[:, [0, 2, nd + 1]] = rng.normal(size=(m, 3))
    r = np.diag([0.5, 2.0])
    r_on = np.array([True, False, False])
    cs_py = cs.copy()
    cv.joseph_stack(cs, idx, na, pos, todo, k, h, r, r_on, flags)
    assert list(flags) == [0, 0, 0]          # source 1 untouched by H and R: nothing to do
    cv.joseph_stack.py_func(cs_py, idx, na, pos, todo, k, h, r, r_on, flags)
    np.testing.assert_allclose(cs_py, cs, rtol=0, atol=1e-12 * np.abs(cs).max())
    ref = _joseph_ref(full[0], k, h, r)
    a = sets[0]
    np.testing.assert_allclose(cs[0, :a.size, :a.size], ref[np.ix_(a, a)], rtol=0,
                               atol=1e-12 * np.abs(ref).max())
    assert np.allclose(np.delete(np.delete(ref, a, 0), a, 1), 0.0)
    np.testing.assert_array_equal(cs[1, :1, :1], full[1][np.ix_(sets[1], sets[1])])
    r_on2 = np.array([False, False, True])     # measurement noise for the empty source
    cv.joseph_stack(cs, idx, na, pos, np.array([False, False, True]), k, h, r, r_on2, flags)
    assert list(flags) == [0, 0, 1]
    sel = np.eye(n)[[0, 2, nd + 4]]
    cols = np.array([0, 2, nd + 4], dtype=np.int64)
    out = cv.select_stack(cs, pos, cols, np.ascontiguousarray(sel[:, cols]))
    np.testing.assert_allclose(out[0], sel @ ref @ sel.T, rtol=1e-12,
                               atol=1e-12 * np.abs(ref).max())
    assert np.all(out[1:] == 0.0)
    ss = np.ascontiguousarray(sel[:, cols])
    np.testing.assert_allclose(cv.select_stack.py_func(cs, pos, cols, ss), out, rtol=1e-14,
                               atol=1e-14)


# ---------------------------------------------------------------- the high baseline
@pytest.fixture(scope="module")
def high_setup():
    sc = load_scenario("high")
    return prepare(sc, build_nominal(sc))


#: a budget subset with every representation: sensitivities (initial state, the map with
#: an owned reset, the gyro constants), covariances with dense noise (nongrav, actuators),
#: with Markov noise and an owned reset (altimeter), with measurement noise (star camera),
#: and a source that never receives anything (TRN noise, the sensor is off)
_SUBSET = ("initial_state", "map", "gyro", "nongrav", "actuators", "altimeter", "starcam_noise",
           "trn_position_noise")


def test_high_baseline_equals_reference_loop(high_setup):
    nominal, sched, model, ticks = high_setup
    masks = source_masks(model, _SUBSET)
    fast = propagate_covariances(model, sched, ticks, masks)
    ref_nav, ref_bud = _loop_ref(model, sched, ticks, masks)
    ev = [sched.events[e] for e in ("pdi", "braking_end", "landing")]
    at = np.searchsorted(fast["ticks"], ev)
    for k in (0, 3):                         # position and site-relative position
        np.testing.assert_allclose(_rss3(fast["nav_error"], k)[at], _rss3(ref_nav, k)[at],
                                   rtol=1e-9)
    scale = np.abs(ref_nav).max(axis=(1, 2))[:, None, None]
    assert np.max(np.abs(fast["nav_error"] - ref_nav) / scale) <= 1e-9
    for b in _SUBSET:
        assert np.max(np.abs(fast["budget"][b] - ref_bud[b]) / scale) <= 1e-9, b
    assert np.all(fast["budget"]["trn_position_noise"] == 0.0)
    assert np.any(fast["budget"]["map"] != 0.0) or np.all(ref_bud["map"] == 0.0)


def test_restart_from_saved_state_continues_the_run(high_setup):
    nominal, sched, model, ticks = high_setup
    masks = source_masks(model, ("initial_state", "nongrav", "altimeter", "starcam_noise"))
    stop = int(sched.events["pdi"]) + 500            # between PDI and the map reset
    whole = propagate_covariances(model, sched, ticks, masks)
    first = propagate_covariances(model, sched, ticks, masks, stop_tick=stop)
    tick, c, p_hat, c_src = first["state"]
    assert tick == stop and set(c_src) == set(masks)
    for v in c_src.values():
        assert v.shape == c.shape and np.array_equal(v, v.T)
    second = propagate_covariances(model, sched, ticks, masks, start=first["state"])
    n2 = second["ticks"].size
    scale = np.abs(whole["nav_error"][-n2:]).max(axis=(1, 2))[:, None, None]
    assert np.max(np.abs(second["nav_error"] - whole["nav_error"][-n2:]) / scale) <= 1e-9
    for b in masks:
        assert np.max(np.abs(second["budget"][b] - whole["budget"][b][-n2:]) / scale) <= 1e-9, b
    assert set(whole["budget"]) == set(masks) and set(SOURCES) >= set(masks)


def test_toy_budget_sums_to_total():
    """A generic model (the 1-D toy of test_lincov) with sensitivity, covariance and
    measurement-noise sources: the contributions add up to the total."""
    from test_lincov import ToyModel, _toy_schedule

    from lincov.engine import event_ticks

    model, sched = ToyModel(r_filter=9.0), _toy_schedule()
    z = np.zeros((6, 6))
    c_p, c_vb = z.copy(), z.copy()
    c_p[0, 0] = 900.0
    c_vb[1, 1], c_vb[4, 4] = 4.0, 25.0
    none = np.zeros(0, dtype=int)
    masks = {"p": dict(c0=c_p, markov=np.zeros(2), cols=none, sensors=(), resets=()),
             "vb": dict(c0=c_vb, markov=np.zeros(2), cols=none, sensors=(), resets=()),
             "noise": dict(c0=z, markov=np.zeros(2), cols=none, sensors=(0,), resets=())}
    out = propagate_covariances(model, sched, event_ticks(sched, 1.5, 1.5), masks)
    total = sum(out["budget"].values())
    np.testing.assert_allclose(total, out["nav_error"], rtol=0,
                               atol=1e-12 * np.abs(out["nav_error"]).max())
    assert np.all(out["budget"]["noise"][:3] == 0.0)          # before the first fix
    assert np.all(np.diagonal(out["budget"]["noise"][-1]) > 0.0)
