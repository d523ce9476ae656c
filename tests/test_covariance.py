"""Structure-aware covariance kernels against dense references (scipy)."""

import numpy as np
import scipy.linalg as sl

from lunarnav import covariance as cv
from lunarnav import discretize as dz


def _model(rng, nd=8, npar=12, scale=0.3):
    fdd = rng.normal(size=(nd, nd)) * scale
    fdp = rng.normal(size=(nd, npar))
    lam = np.zeros(npar)
    lam[npar // 2:] = -rng.uniform(1e-3, 1e-2, npar - npar // 2)
    g = rng.normal(size=(nd, nd))
    sdd = g @ g.T * 0.01
    return fdd, fdp, lam, sdd


def test_discretize_against_dense_van_loan():
    rng = np.random.default_rng(2)
    nd, npar = 8, 12
    fdd, fdp, lam, sdd = _model(rng, nd, npar)
    dt = 2.0
    f = np.zeros((nd + npar,) * 2)
    f[:nd, :nd] = fdd
    f[:nd, nd:] = fdp
    f[nd:, nd:] = np.diag(lam)
    phi = sl.expm(f * dt)
    phi_dd, phi_dp, phi_p, q_dd = dz.discretize(fdd, fdp, lam, sdd, dt)
    np.testing.assert_allclose(phi_dd, phi[:nd, :nd], rtol=0, atol=1e-12 * np.abs(phi).max())
    np.testing.assert_allclose(phi_p, np.diag(phi[nd:, nd:]), rtol=1e-14)
    np.testing.assert_allclose(phi_dp, phi[:nd, nd:], rtol=0, atol=1e-12 * np.abs(phi[:nd, nd:]).max())
    v = np.zeros((2 * nd, 2 * nd))
    v[:nd, :nd] = -fdd * dt
    v[:nd, nd:] = sdd * dt
    v[nd:, nd:] = fdd.T * dt
    e = sl.expm(v)
    q_ref = e[nd:, nd:].T @ e[:nd, nd:]
    np.testing.assert_allclose(q_dd, q_ref, rtol=0, atol=1e-12 * np.abs(q_ref).max())
    for got, exp in zip(dz.discretize(fdd, fdp, lam, sdd, dt), dz.discretize.py_func(fdd, fdp, lam, sdd, dt)):
        np.testing.assert_allclose(got, exp, rtol=1e-12, atol=1e-14)


def test_propagate_equals_dense_product():
    rng = np.random.default_rng(3)
    nd, npar = 8, 12
    n = nd + npar
    fdd, fdp, lam, sdd = _model(rng, nd, npar)
    phi_dd, phi_dp, phi_p, q_dd = dz.discretize(fdd, fdp, lam, sdd, 1.5)
    q_p = rng.uniform(0, 1, npar)
    a = rng.normal(size=(n, n))
    p = a @ a.T
    phi = np.zeros((n, n))
    phi[:nd, :nd] = phi_dd
    phi[:nd, nd:] = phi_dp
    phi[nd:, nd:] = np.diag(phi_p)
    q = np.zeros((n, n))
    q[:nd, :nd] = q_dd
    q[nd:, nd:] = np.diag(q_p)
    ref = phi @ p @ phi.T + q
    got = p.copy()
    cv.propagate(got, nd, phi_dd, phi_dp, phi_p, q_dd, q_p)
    np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-12 * np.abs(ref).max())
    assert np.array_equal(got, got.T)


def test_joseph_update_general_and_optimal_gain():
    rng = np.random.default_rng(4)
    n, m = 20, 3
    a = rng.normal(size=(n, n))
    p = a @ a.T
    h = rng.normal(size=(m, n))
    r = np.diag(rng.uniform(0.5, 2.0, m))
    k_opt = np.linalg.solve(h @ p @ h.T + r, h @ p).T      # the optimal gain (eq. 62)
    ident = np.eye(n)
    # optimal gain: Joseph equals (I - K H) P
    got = cv.joseph_update(p, k_opt, h, r)
    np.testing.assert_allclose(got, (ident - k_opt @ h) @ p, rtol=0, atol=1e-10 * np.abs(p).max())
    # arbitrary gain: the full Joseph expression
    k = rng.normal(size=(n, m)) * 0.1
    ref = (ident - k @ h) @ p @ (ident - k @ h).T + k @ r @ k.T
    np.testing.assert_allclose(cv.joseph_update(p, k, h, r), ref, rtol=0, atol=1e-10 * np.abs(ref).max())
    np.testing.assert_allclose(cv.joseph_update.py_func(p, k, h, r), ref, rtol=0, atol=1e-10 * np.abs(ref).max())
    # the gain comes from a solve: K S = P H^T
    np.testing.assert_allclose(k_opt @ (h @ p @ h.T + r), p @ h.T, rtol=1e-10, atol=1e-10)


def test_markov_q_exact():
    phi = np.exp(-np.array([0.0, 0.5, 1e3]))
    var = np.array([4.0, 4.0, 4.0])
    np.testing.assert_allclose(cv.markov_q(phi, var), var * (1 - phi**2))
