"""The optimized LinCov kernels and loop against straightforward reference implementations.

The kernel references are the plain forms the fast paths replace: one Taylor series per
quantity (``_discretize_ref``), the dense structured propagation (``_propagate_ref``) and
the dense Joseph update (``_joseph_ref``). The loop's reference (``_dense_reference``) is
written independently from the definitions: full dense matrices, one Van Loan exponential
per interval, textbook Joseph updates and one full 165 x 165 covariance per budget source.
"""

import numpy as np
import pytest

from flight_sw.schedule import ALTIMETER, STARCAM
from lincov.engine import SOURCES, Trial, prepare, propagate_covariances, source_masks
from lunarnav import covariance as cv
from lunarnav import discretize as dz
from lunarnav.scenario import load_scenario
from trajectory.design import build_nominal


# ---------------------------------------------------------------- reference implementations
def _scaling(f, dt):
    """``(k, h)``: halvings that bring ``|F|_inf h`` to 1/4 or less, and ``h = dt / 2^k``."""
    norm, k = np.max(np.sum(np.abs(f), axis=1)) * dt, 0
    while norm > 0.25:
        norm, k = norm * 0.5, k + 1
    return k, dt * 0.5 ** k


def _phi_gamma(f, dt):
    """``Phi = expm(F dt)`` and ``Gamma = int_0^dt expm(F u) du`` (Taylor + doubling)."""
    nd = f.shape[0]
    k, h = _scaling(f, dt)
    a = f * h
    phi, gam, term = np.eye(nd), np.eye(nd) * h, np.eye(nd)
    for n in range(1, 13):
        term = (term @ a) / n
        phi += term
        gam += term * (h / (n + 1))
    for _ in range(k):
        gam = gam + phi @ gam
        phi = phi @ phi
    return phi, gam


def _process_noise(f_dd, s_dd, dt):
    """``Q = int_0^dt expm(F u) S expm(F u)^T du`` (Van Loan's integral): series on
    ``dt / 2^k``, then ``k`` doublings ``Q(2h) = Q(h) + Phi(h) Q(h) Phi(h)^T``."""
    nd = f_dd.shape[0]
    k, h = _scaling(f_dd, dt)
    m = np.array(s_dd, dtype=float)
    q, c = m * h, h
    for n in range(1, 13):
        m = f_dd @ m + m @ f_dd.T
        c *= h / (n + 1)
        q += c * m
    ph, term = np.eye(nd), np.eye(nd)
    for n in range(1, 13):
        term = (term @ (f_dd * h)) / n
        ph += term
    for _ in range(k):
        q = q + ph @ q @ ph.T
        ph = ph @ ph
    return 0.5 * (q + q.T)


def _discretize_ref(f_dd, f_dp, lam, s_dd, dt):
    """Phi/Gamma series, a separate Van Loan series for Q and one series per decay rate."""
    nd = f_dd.shape[0]
    phi, gam = _phi_gamma(f_dd, dt)
    q_dd = _process_noise(f_dd, s_dd, dt)
    phi_dp = np.zeros_like(f_dp)
    for j in range(f_dp.shape[1]):
        if not np.any(f_dp[:, j]):
            continue
        if lam[j] == 0.0:
            g = gam
        else:
            g = _phi_gamma(f_dd - lam[j] * np.eye(nd), dt)[1] * np.exp(lam[j] * dt)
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


# ---------------------------------------------------------------- the loop, dense reference
def _expm(a):
    """``exp(a)``: Taylor series (degree 18) on ``a / 2^k`` with ``|a / 2^k|_inf <= 1/2``,
    then ``k`` squarings (truncation below 1e-22 relative)."""
    k = max(0, int(np.ceil(np.log2(max(np.abs(a).sum(axis=1).max(), 1e-300) / 0.5))))
    x = a / 2.0 ** k
    out, term = np.eye(a.shape[0]), np.eye(a.shape[0])
    for m in range(1, 19):
        term = term @ x / m
        out = out + term
    for _ in range(k):
        out = out @ out
    return out


def _van_loan(f, s, dt):
    """``Phi = exp(F dt)`` and ``Q = int_0^dt exp(F u) S exp(F u)^T du`` from one exponential
    of ``[[-F, S], [0, F^T]] dt`` (Van Loan 1978)."""
    n = f.shape[0]
    a = np.zeros((2 * n, 2 * n))
    a[:n, :n], a[:n, n:], a[n:, n:] = -f, s, f.T
    e = _expm(a * dt)
    phi = e[n:, n:].T
    return phi, phi @ e[:n, n:]


def _full(f_dd, f_dp, lam):
    """The full dynamics matrix ``[[F_dd, F_dp], [0, diag(lam)]]``."""
    nd = f_dd.shape[0]
    f = np.zeros((nd + lam.size,) * 2)
    f[:nd, :nd], f[:nd, nd:], f[nd:, nd:] = f_dd, f_dp, np.diag(lam)
    return f


def _redraw(c, idx, var):
    """A fresh independent draw of the states ``idx``: no correlation, variance ``var``."""
    c[idx, :] = 0.0
    c[:, idx] = 0.0
    if var is not None:
        c[idx, idx] = var


def _dense_reference(model, schedule, ticks, masks, start):
    """The LinCov loop written from its definitions, every covariance full and dense.

    Per interval: ``Phi`` and the dense-noise ``Q`` of the full continuous model from one
    Van Loan exponential, the Markov driving noise ``var (1 - exp(2 lam dt))`` on the
    diagonal, ``C <- Phi C Phi^T + Q``; the tier resets; per measurement the onboard gain
    ``K = P H^T (H P H^T + R)^-1``, ``P <- (I - K H) P (I - K H)^T + K R K^T`` and, with
    ``L = [0; K]`` on the navigation rows, ``C <- (I + L H_aug) C (I + L H_aug)^T + L R L^T``.
    A budget source carries its own full covariance: its initial blocks, its dense noise
    columns, its Markov noise, its sensors' measurement noise and its resets.
    Returns the final ``(C, P_hat, {source: C_s})`` and ``S C S^T`` (nav error) at the
    output ticks after the start.
    """
    step, nd, n = schedule.step, model.nd, model.n_aug
    _, c, p_hat, c_src = start
    c, p_hat = c.copy(), p_hat.copy()
    c_src = {b: v.copy() for b, v in c_src.items()}
    se = model.sel_err
    nav_err = {}
    m_start = np.searchsorted(schedule.meas_tick, ticks, side="left")
    m_stop = np.searchsorted(schedule.meas_tick, ticks, side="right")
    for j in range(1, ticks.size):
        a, b = int(ticks[j - 1]), int(ticks[j])
        dt = (b - a) * step
        s = model.step(a * step, b * step, bool(schedule.accel_on[a]),
                       bool(schedule.thrusting[a]))

        def noise(cols):
            g = s.b_w[:, cols]
            out = np.zeros((n, n))
            out[:nd, :nd] = (g * s.s_w[cols]) @ g.T
            return out

        f = _full(s.f_dd, s.f_dp, s.lam)
        phi, q = _van_loan(f, noise(np.arange(s.s_w.size)), dt)
        q_p = s.var_p * (1.0 - np.exp(2.0 * s.lam * dt))
        q[nd:, nd:] += np.diag(q_p)
        c = phi @ c @ phi.T + q
        fh = _full(s.fh_dd, s.fh_dp, s.lam_h)
        sh = np.zeros(fh.shape)
        sh[:model.nd_nav, :model.nd_nav] = s.sh_dd
        phi_h, q_h = _van_loan(fh, sh, dt)
        q_h[model.nd_nav:, model.nd_nav:] += np.diag(s.var_h * (1.0 - np.exp(2.0 * s.lam_h * dt)))
        p_hat = phi_h @ p_hat @ phi_h.T + q_h
        for name, mk in masks.items():
            q_s = _van_loan(f, noise(mk["cols"]), dt)[1] if mk["cols"].size else np.zeros((n, n))
            q_s[nd:, nd:] += np.diag(q_p * mk["markov"])
            c_src[name] = phi @ c_src[name] @ phi.T + q_s
        for rs in model.resets.get(b, ()):
            _redraw(c, rs.truth_struct, rs.var_truth)
            _redraw(c, rs.nav_struct, None)
            for name, mk in masks.items():
                _redraw(c_src[name], rs.truth_struct,
                        rs.var_truth if rs.owner in mk["resets"] else None)
                _redraw(c_src[name], rs.nav_struct, None)
            _redraw(p_hat, rs.nav_index, rs.var_filter)
        for e in range(m_start[j], m_stop[j]):
            sensor = int(schedule.meas_sensor[e])
            m = model.measurement(b, sensor)
            h, r = m.h_nav, m.r_filter
            k = p_hat @ h.T @ np.linalg.inv(h @ p_hat @ h.T + r)
            a_nav = np.eye(p_hat.shape[0]) - k @ h
            p_hat = a_nav @ p_hat @ a_nav.T + k @ r @ k.T
            ell = np.zeros((n, k.shape[1]))
            ell[model.nav_in_struct] = k
            a_aug = np.eye(n) + ell @ m.h_aug
            c = a_aug @ c @ a_aug.T + ell @ m.r_truth @ ell.T
            for name, mk in masks.items():
                r_s = m.r_truth if sensor in mk["sensors"] else np.zeros_like(m.r_truth)
                c_src[name] = a_aug @ c_src[name] @ a_aug.T + ell @ r_s @ ell.T
        if b in set(schedule.output_ticks.tolist()):
            nav_err[b] = se @ c @ se.T
    return c, p_hat, c_src, nav_err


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


def _assert_matches_reference(fdd, fdp, lam, s, dt, got):
    """``got = (phi, phi_dp, phi_p, q)`` of the densities ``s`` against
    :func:`_discretize_ref` of each, to 1e-12 of each quantity's largest value."""
    phi, phi_dp, phi_p, q = got
    for k in range(s.shape[0]):
        ref = _discretize_ref(fdd, fdp, lam, s[k], dt)
        for x, exp in zip((phi, phi_dp, phi_p, q[k]), ref):
            np.testing.assert_allclose(x, exp, rtol=0, atol=1e-12 * max(np.abs(exp).max(), 1e-300))


@pytest.mark.parametrize("dt", [0.3, 2.0, 9.0])
def test_discretize_multi_matches_reference(dt):
    rng = np.random.default_rng(11)
    fdd, fdp, lam, sdd = _model(rng)
    s2 = np.array([sdd, np.diag(rng.uniform(0, 1, fdd.shape[0])), 0.3 * sdd])
    phi, phi_dp, phi_p, q = dz.discretize_multi(fdd, fdp, lam, s2, dt)
    _assert_matches_reference(fdd, fdp, lam, s2, dt, (phi, phi_dp, phi_p, q))
    # linear in the densities, exactly symmetric
    np.testing.assert_allclose(q[2], 0.3 * q[0], rtol=1e-13, atol=1e-13 * np.abs(q[0]).max())
    assert np.array_equal(q, np.transpose(q, (0, 2, 1)))
    # plain discretize is the one-density case
    for got, exp in zip(dz.discretize(fdd, fdp, lam, sdd, dt), (phi, phi_dp, phi_p, q[0])):
        np.testing.assert_allclose(got, exp, rtol=1e-14, atol=1e-15 * np.abs(exp).max())
    py = dz.discretize_multi.py_func(fdd, fdp, lam, s2, dt)
    for got, exp in zip(py, (phi, phi_dp, phi_p, q)):
        np.testing.assert_allclose(got, exp, rtol=0, atol=1e-12)


def _block_model(rng):
    """A model whose dynamic states split into blocks {0, 5}, {1, 3, 6}, {2, 4, 7, 8} and
    {9} (interleaved), a density that joins the first two blocks and one on the third,
    coupling columns into two of them only."""
    nd, npar = 10, 6
    blocks = ([0, 5], [1, 3, 6], [2, 4, 7, 8], [9])
    fdd = np.zeros((nd, nd))
    for b in blocks:
        fdd[np.ix_(b, b)] = rng.normal(size=(len(b), len(b))) * 0.6
    fdd[9, 9] = 0.0                                         # a lone state without dynamics
    fdp = np.zeros((nd, npar))
    fdp[[1, 3], 0] = rng.normal(size=2)
    fdp[[2, 8], 2] = rng.normal(size=2)
    fdp[[0, 2, 7], 4] = rng.normal(size=3)                 # one column on two blocks
    lam = np.array([0.0, -0.1, -2.0, 0.0, -0.05, -1.0])
    s = np.zeros((3, nd, nd))
    g = rng.normal(size=(5, 2))
    s[0][np.ix_([0, 5, 3], [0, 5, 3])] = (g[:3] @ g[:3].T) * 0.01   # joins blocks 1 and 2
    s[1][np.ix_([4, 8], [4, 8])] = (g[3:] @ g[3:].T) * 0.01
    return blocks, fdd, fdp, lam, s


@pytest.mark.parametrize("dt", [0.3, 4.0])
def test_discretize_multi_splits_block_diagonal_models(dt):
    """Blocks of the patterns of F and the densities are discretized one by one: the same
    Phi, coupling and noise as the whole-matrix reference, exact zeros between blocks."""
    rng = np.random.default_rng(21)
    blocks, fdd, fdp, lam, s = _block_model(rng)
    label, count = dz._components(fdd, s[:2])
    assert count == 3                                      # {0,5,1,3,6}, {2,4,7,8}, {9}
    assert len({label[i] for i in (0, 5, 1, 3, 6)}) == 1 and label[2] == label[8] != label[0]
    phi, phi_dp, phi_p, q = dz.discretize_multi(fdd, fdp, lam, s, dt)
    _assert_matches_reference(fdd, fdp, lam, s, dt, (phi, phi_dp, phi_p, q))
    apart = label[:, None] != label[None, :]
    assert not np.any(phi[apart]) and not np.any(q[:, apart]) and not np.any(q[2])
    assert phi[9, 9] == 1.0 and not np.any(phi_dp[9])
    assert np.array_equal(q, np.transpose(q, (0, 2, 1)))
    py = dz.discretize_multi.py_func(fdd, fdp, lam, s, dt)
    for got, exp in zip(py, (phi, phi_dp, phi_p, q)):
        np.testing.assert_allclose(got, exp, rtol=0, atol=1e-13 * max(np.abs(exp).max(), 1.0))


@pytest.mark.parametrize("dt", [0.3, 4.0])
def test_discretize_multi_closed_forms_and_shared_gamma(dt):
    """A single state with dynamics, inputs and noise takes the closed forms; a block with
    more columns of one rate than states carries that rate's Gamma; a lone block with
    nothing is the identity. All match the whole-matrix reference."""
    rng = np.random.default_rng(24)
    nd, npar = 6, 12
    fdd = np.zeros((nd, nd))
    fdd[0, 0] = -0.4                                        # {0}: one state, stable
    fdd[1, 1] = 3e-7                                        # {1}: one state, nearly still
    b = [2, 3, 4]                                           # {2, 3, 4}: one block
    fdd[np.ix_(b, b)] = rng.normal(size=(3, 3)) * 0.5       # {5}: nothing at all
    fdp = np.zeros((nd, npar))
    fdp[0, [0, 1, 6]] = rng.normal(size=3)
    fdp[1, 2] = 1.3
    fdp[np.ix_(b, [3, 4, 5, 7, 8, 9, 10])] = rng.normal(size=(3, 7))
    lam = np.zeros(npar)
    lam[[6, 7, 8, 9, 10]] = -0.02                           # 5 columns of one rate > 3 states
    lam[[1, 5]] = [-0.4, -1.5]                              # a rate equal to f (0): limit case
    s = np.zeros((2, nd, nd))
    s[0, 0, 0], s[0, 1, 1] = 0.7, 0.2
    g = rng.normal(size=(3, 2))
    s[1][np.ix_(b, b)] = g @ g.T * 0.01
    label, count = dz._components(fdd, s)
    assert count == 4
    got = dz.discretize_multi(fdd, fdp, lam, s, dt)
    _assert_matches_reference(fdd, fdp, lam, s, dt, got)
    phi, phi_dp, _, q = got
    assert phi[5, 5] == 1.0 and not np.any(phi[5, :5]) and not np.any(q[:, 5])
    assert phi[0, 0] == np.exp(-0.4 * dt)
    py = dz.discretize_multi.py_func(fdd, fdp, lam, s, dt)
    for a, e in zip(py, got):
        np.testing.assert_allclose(a, e, rtol=0, atol=1e-13 * max(np.abs(e).max(), 1.0))


def test_kalman_update_inplace_matches_dense():
    rng = np.random.default_rng(22)
    n, m = 24, 3
    a = rng.normal(size=(n, n))
    p = a @ a.T
    h = np.zeros((m, n))
    h[:, [2, 7, 11, 19]] = rng.normal(size=(m, 4))
    r = np.diag(rng.uniform(0.5, 2.0, m))
    k_ref = p @ h.T @ np.linalg.inv(h @ p @ h.T + r)
    got = p.copy()
    k = cv.kalman_update_inplace(got, h, r)
    np.testing.assert_allclose(k, k_ref, rtol=0, atol=1e-12 * np.abs(k_ref).max())
    ref = _joseph_ref(p, k_ref, h, r)
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-12 * np.abs(ref).max())
    assert np.array_equal(got, got.T)
    k_py = cv.kalman_update_inplace.py_func(p.copy(), h, r)
    np.testing.assert_allclose(k_py, k, rtol=0, atol=1e-13 * np.abs(k).max())
    bad = p.copy()
    assert np.all(np.isnan(cv.kalman_update_inplace(bad, h, -10.0 * np.abs(r) - 1e9)))


def test_propagate_sparse_columns_match_dense():
    rng = np.random.default_rng(12)
    nd, npar = 9, 14
    fdd, fdp, lam, sdd = _model(rng, nd, npar)
    phi_dd, phi_dp, phi_p, q_dd = dz.discretize(fdd, fdp, lam, sdd, 1.5)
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


def test_propagate_block_diagonal_transition_on_a_view():
    """The zeros of a block-diagonal Phi are skipped; a covariance that is a view into a
    larger array (a budget source's active set) is updated in place alike."""
    rng = np.random.default_rng(23)
    _, fdd, fdp, lam, s = _block_model(rng)
    phi_dd, phi_dp, phi_p, q = dz.discretize_multi(fdd, fdp, lam, s, 2.0)
    nd, npar = fdp.shape
    q_p = rng.uniform(0, 1, npar)
    a = rng.normal(size=(nd + npar,) * 2)
    p = a @ a.T
    ref = p.copy()
    _propagate_ref(ref, nd, phi_dd, phi_dp, phi_p, q[0], q_p)
    store = np.zeros((2, 20, 20))
    store[1, :nd + npar, :nd + npar] = p
    view = store[1, :nd + npar, :nd + npar]
    cv.propagate(view, nd, phi_dd, phi_dp, phi_p, q[0], q_p)
    np.testing.assert_allclose(view, ref, rtol=0, atol=1e-12 * np.abs(ref).max())
    assert np.array_equal(view, view.T) and not np.any(store[0])
    assert not np.any(store[1, nd + npar:]) and not np.any(store[1, :, nd + npar:])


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
    phi_dd, phi_dp, phi_p, _ = dz.discretize(fdd, fdp, lam, sdd, 1.0)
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
    phi_dd, phi_dp, phi_p, q_dd = dz.discretize(fdd, fdp, lam, sdd, 1.0)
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
    # rows of two nonzeros (truth minus navigation), one on a state outside every set
    sel = np.zeros((3, n))
    sel[0, [0, nd + 4]] = [1.0, -1.0]
    sel[1, [2, 0]] = [0.5, 2.0]
    sel[2, [1, nd + 5]] = [1.0, -3.0]
    cols = np.flatnonzero(np.any(sel != 0.0, axis=0)).astype(np.int64)
    out = cv.select_stack(cs, pos, cols, np.ascontiguousarray(sel[:, cols]))
    full0 = np.zeros((n, n))
    full0[np.ix_(a, a)] = cs[0, :a.size, :a.size]
    np.testing.assert_allclose(out[0], sel @ full0 @ sel.T, rtol=1e-12,
                               atol=1e-12 * np.abs(ref).max())
    assert np.array_equal(out, np.transpose(out, (0, 2, 1)))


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


def _window(sched, ticks, model, before=6, after=6):
    """The grid ticks around the map tier switch (powered flight, star camera and altimeter
    fixes, a reset owned by the map)."""
    (tick,) = model.resets
    i = int(np.searchsorted(ticks, tick))
    return ticks[i - before:i + after + 1]


def _normalized(a, b, c_ref):
    """``max |a - b|`` scaled by the total's standard deviations ``sqrt(C_ii C_jj)``."""
    d = np.sqrt(np.maximum(np.diag(c_ref), 1e-300))
    return float(np.max(np.abs(a - b) / np.outer(d, d)))


def test_engine_equals_dense_reference(high_setup):
    """The engine's loop against :func:`_dense_reference` over a window of the high baseline
    with a budget of every representation, from the same state.

    Both evaluate the same linear recursion in double precision: each interval and update
    costs a few ``n eps ~ 165 x 1.1e-16 ~ 2e-14`` of the standard deviations (the series
    truncate below 1e-17, the Joseph form is stable), about 1e-12 after the window's dozen
    intervals and two dozen updates. 1e-9 leaves that three orders of margin and is
    far below any change of the model: the last check shows a 1e-4 relative change of
    one sensor's noise is seen.
    """
    nominal, sched, model, ticks = high_setup
    masks = source_masks(model, _SUBSET)
    win = _window(sched, ticks, model)
    assert sched.thrusting[win[0]] and model.resets.keys() <= set(win.tolist())
    m = (sched.meas_tick > win[0]) & (sched.meas_tick <= win[-1])
    assert {STARCAM, ALTIMETER} <= set(sched.meas_sensor[m].tolist())
    start = propagate_covariances(model, sched, ticks, masks, stop_tick=int(win[0]))["state"]
    stop = int(win[-1])
    fast = propagate_covariances(model, sched, win, masks, start=start, stop_tick=stop)
    c, p_hat, c_src, nav_err = _dense_reference(model, sched, win, masks, start)
    _, c_f, p_f, src_f = fast["state"]
    assert _normalized(c_f, c, c) <= 1e-9
    assert _normalized(p_f, p_hat, p_hat) <= 1e-9
    for b in _SUBSET:
        assert _normalized(src_f[b], c_src[b], c) <= 1e-9, b
    assert np.all(src_f["trn_position_noise"] == 0.0)
    assert np.any(src_f["map"] != 0.0)
    after = fast["ticks"] > win[0]
    assert nav_err and sorted(nav_err) == fast["ticks"][after].tolist()
    for t, got in zip(fast["ticks"][after], fast["nav_error"][after]):
        assert _normalized(got, nav_err[t], nav_err[t]) <= 1e-9
    # the comparison sees a 1e-4 change of the star camera's true noise
    r = model.measurement(int(sched.meas_tick[m][0]), STARCAM).r_truth
    none = np.zeros(0, dtype=int)
    off = Trial(sensor=STARCAM, markov=none, var_truth=np.zeros(0), var_filter=np.zeros(0),
                r_truth=r * (1.0 + 1e-4), r_filter=r)
    worse = propagate_covariances(model, sched, win, masks, start=start, stop_tick=stop,
                                  trial=off)["state"]
    assert _normalized(worse[1], c, c) > 1e-7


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


def test_inputs_ahead_share_the_work_and_keep_the_order():
    """The look-ahead of the compiled loop (lincov.loop._ahead): every item once and in
    order, whoever computes it; the caller computes items itself while it would wait (so
    inputs and propagation balance on two cores); an error reaches the caller at its item."""
    import threading
    import time

    from lincov.loop import _ahead

    who = {}

    def fn(i):
        who[i] = threading.current_thread().name
        time.sleep(0.01)
        return i * i

    n = 12
    assert list(_ahead(fn, [(i,) for i in range(n)], 1)) == [i * i for i in range(n)]
    assert sorted(who) == list(range(n))
    callers = {i for i, name in who.items() if name == threading.current_thread().name}
    assert callers and len(callers) < n            # both threads computed items
    assert list(_ahead(fn, [(i,) for i in range(n)], 0)) == [i * i for i in range(n)]

    def bad(i):
        if i == 5:
            raise ValueError("item 5")
        return i

    got = []
    with pytest.raises(ValueError, match="item 5"):
        for r in _ahead(bad, [(i,) for i in range(n)], 1):
            got.append(r)
    assert got == [0, 1, 2, 3, 4]
    # a consumer that stops early ends the threads
    gen = _ahead(fn, [(i,) for i in range(n)], 1)
    assert next(gen) == 0
    gen.close()
    assert not [t for t in threading.enumerate() if t.name == "lincov-ahead"]
