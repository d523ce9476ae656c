"""Structure-aware covariance kernels shared by the onboard filter and LinCov.

Every covariance here is ordered ``[dynamic | Markov]``: the first ``nd`` states have
a dense linear dynamics block, the remaining ones are first-order Markov states with a
diagonal transition (spec.md: exact discretization ``phi = exp(-dt/tau)``,
``q = sigma^2 (1 - phi^2)``). The navigation layout (12 dynamic + 69 Markov) and the
truth layout (15 + 69) of :mod:`lunarnav.states` already have that order; LinCov
permutes its augmented state into it.

The transition over one step of length ``dt`` with the continuous model

    d/dt [xd; xp] = [[F_dd, F_dp], [0, diag(lam)]] [xd; xp] + noise

is ``Phi = [[Phi_dd, Phi_dp], [0, diag(phi_p)]]`` with ``Phi_dd = expm(F_dd dt)`` and
``Phi_dp[:, j] = int_0^dt expm(F_dd (dt - s)) f_dp[:, j] exp(lam_j s) ds``, all exact for
a model held constant over the step; the dense-block process noise is exact too.
No full-matrix exponential is ever formed: only ``nd x nd`` series.
"""

import numpy as np
from numba import njit


@njit(cache=True)
def expm(a):
    """Matrix exponential by scaling and squaring with a degree-12 Taylor series.

    Accurate to ~1e-15 relative for the small dense blocks used here (n <= 60).
    """
    n = a.shape[0]
    norm = 0.0
    for i in range(n):
        s = 0.0
        for j in range(n):
            s += abs(a[i, j])
        if s > norm:
            norm = s
    k = 0
    while norm > 0.25:
        norm *= 0.5
        k += 1
    scale = 0.5 ** k
    x = a * scale
    result = np.eye(n)
    term = np.eye(n)
    for m in range(1, 13):
        term = (term @ x) / m
        result += term
    for _ in range(k):
        result = result @ result
    return result


@njit(cache=True)
def _inf_norm(f):
    norm = 0.0
    for i in range(f.shape[0]):
        s = 0.0
        for j in range(f.shape[1]):
            s += abs(f[i, j])
        if s > norm:
            norm = s
    return norm


@njit(cache=True)
def phi_gamma(f, dt):
    """``Phi = expm(F dt)`` and ``Gamma = int_0^dt expm(F u) du`` (Taylor + doubling)."""
    nd = f.shape[0]
    norm = _inf_norm(f) * dt
    k = 0
    while norm > 0.25:
        norm *= 0.5
        k += 1
    h = dt * 0.5 ** k
    a = f * h
    phi = np.eye(nd)
    gam = np.eye(nd) * h
    term = np.eye(nd)
    for n in range(1, 13):
        term = (term @ a) / n
        phi += term
        gam += term * (h / (n + 1))
    for _ in range(k):
        gam = gam + phi @ gam
        phi = phi @ phi
    return phi, gam


@njit(cache=True)
def process_noise(f_dd, s_dd, dt):
    """``Q = int_0^dt expm(F u) S expm(F u)^T du`` for constant ``F`` (Van Loan's integral).

    Series on ``dt / 2^k`` then ``k`` doublings ``Q(2h) = Q(h) + Phi(h) Q(h) Phi(h)^T``.
    Linear in ``S``: the noise of independent sources can be discretized one by one.
    """
    nd = f_dd.shape[0]
    f = np.ascontiguousarray(f_dd)
    ft = np.ascontiguousarray(f_dd.T)
    norm = _inf_norm(f) * dt
    k = 0
    while norm > 0.25:
        norm *= 0.5
        k += 1
    h = dt * 0.5 ** k
    m = np.ascontiguousarray(s_dd).copy()
    q = m * h
    c = h
    for n in range(1, 13):
        m = f @ m + m @ ft
        c *= h / (n + 1)
        q += c * m
    ph = np.eye(nd)
    term = np.eye(nd)
    a = f * h
    for n in range(1, 13):
        term = (term @ a) / n
        ph += term
    for _ in range(k):
        q = q + ph @ q @ ph.T
        ph = ph @ ph
    return 0.5 * (q + q.T)


@njit(cache=True)
def discretize(f_dd, f_dp, lam, s_dd, dt):
    """Discrete transition and process noise of the ``[dynamic | Markov]`` model.

    ``Phi_dd``, ``Gamma`` and the dense-block noise ``Q_dd = int_0^dt e^{Fu} S e^{F^T u} du``
    come from Taylor series on ``dt / 2^k`` followed by ``k`` doublings
    (``Phi(2h) = Phi(h)^2``, ``Gamma(2h) = (I + Phi(h)) Gamma(h)``,
    ``Q(2h) = Q(h) + Phi(h) Q(h) Phi(h)^T``): only ``nd x nd`` products. The coupling
    block is exact: the column of a Markov state with rate ``lam`` is
    ``exp(lam dt) Gamma(F - lam I) f_dp[:, j]``, one extra series per distinct rate
    (random constants share ``Gamma``).

    Parameters
    ----------
    f_dd : (nd, nd) dense dynamics block
    f_dp : (nd, np) coupling of the Markov states into the dynamic states
    lam : (np,) Markov decay rates (``-1/tau``; 0 for random constants)
    s_dd : (nd, nd) white-noise intensity driving the dynamic states (spectral density)
    dt : step (s)

    Returns
    -------
    phi_dd (nd, nd), phi_dp (nd, np), phi_p (np,), q_dd (nd, nd)
    """
    nd = f_dd.shape[0]
    npar = f_dp.shape[1]
    f = np.ascontiguousarray(f_dd)
    fdp = np.ascontiguousarray(f_dp)
    phi, gam = phi_gamma(f, dt)
    q_dd = process_noise(f, s_dd, dt)
    # coupling block, exact per distinct decay rate
    phi_dp = np.zeros((nd, npar))
    seen = np.zeros(8)
    nseen = 0
    gams = np.zeros((8, nd, nd))
    for j in range(npar):
        nz = False
        for i in range(nd):
            if fdp[i, j] != 0.0:
                nz = True
                break
        if not nz:
            continue
        lj = lam[j]
        if lj == 0.0:
            g = gam
        else:
            idx = -1
            for s in range(nseen):
                if seen[s] == lj:
                    idx = s
                    break
            if idx < 0:
                if nseen < 8:
                    _, gl = phi_gamma(f - lj * np.eye(nd), dt)
                    gams[nseen] = gl * np.exp(lj * dt)
                    seen[nseen] = lj
                    idx = nseen
                    nseen += 1
                    g = gams[idx]
                else:
                    _, gl = phi_gamma(f - lj * np.eye(nd), dt)
                    g = gl * np.exp(lj * dt)
            else:
                g = gams[idx]
        for i in range(nd):
            acc = 0.0
            for l in range(nd):
                acc += g[i, l] * fdp[l, j]
            phi_dp[i, j] = acc
    phi_p = np.exp(lam * dt)
    return phi, phi_dp, phi_p, q_dd


@njit(cache=True)
def markov_q(phi_p, var_p):
    """Exact discrete driving-noise variance of Markov states: ``var (1 - phi^2)``."""
    return var_p * (1.0 - phi_p * phi_p)


@njit(cache=True)
def propagate(p, nd, phi_dd, phi_dp, phi_p, q_dd, q_p):
    """``P <- Phi P Phi^T + Q`` for the ``[dynamic | Markov]`` structure (in place).

    Cost ``O(nd n^2)`` instead of ``O(n^3)``; ``Q = blockdiag(q_dd, diag(q_p))``.
    """
    n = p.shape[0]
    npar = n - nd
    pdd = np.ascontiguousarray(p[:nd, :nd])
    pdp = np.ascontiguousarray(p[:nd, nd:])
    ppp = np.ascontiguousarray(p[nd:, nd:])
    # rows: A = Phi_dd P_d. + Phi_dp P_p.
    a_dd = phi_dd @ pdd + phi_dp @ pdp.T
    a_dp = phi_dd @ pdp + phi_dp @ ppp
    new_dd = a_dd @ phi_dd.T + a_dp @ phi_dp.T + q_dd
    new_dp = a_dp * phi_p.reshape(1, npar)
    for i in range(npar):
        fi = phi_p[i]
        for j in range(i, npar):
            v = fi * ppp[i, j] * phi_p[j]
            p[nd + i, nd + j] = v
            p[nd + j, nd + i] = v
        p[nd + i, nd + i] += q_p[i]
    for i in range(nd):
        for j in range(nd):
            p[i, j] = 0.5 * (new_dd[i, j] + new_dd[j, i])
        for j in range(npar):
            p[i, nd + j] = new_dp[i, j]
            p[nd + j, i] = new_dp[i, j]


@njit(cache=True)
def kalman_gain(p, h, r):
    """Gain ``K = P H^T (H P H^T + R)^-1`` by a linear solve (eq. 62). Returns (K, PH^T, S)."""
    pht = p @ h.T
    s = h @ pht + r
    s = 0.5 * (s + s.T)
    k = np.linalg.solve(s, pht.T).T
    return k, pht, s


@njit(cache=True)
def joseph_update(p, k, h, r):
    """Joseph-form update ``(I - K H) P (I - K H)^T + K R K^T`` (eq. 61), valid for any gain.

    ``O(m n^2)`` with ``m`` the measurement dimension; returns a new symmetric matrix.
    """
    n = p.shape[0]
    m = h.shape[0]
    w = h @ p                      # (m, n)
    hw = w @ h.T + r               # (m, m) = H P H^T + R
    u = k @ hw                     # (n, m)
    out = np.empty_like(p)
    for i in range(n):
        for j in range(i, n):
            acc = p[i, j]
            for a in range(m):
                acc += -k[i, a] * w[a, j] - w[a, i] * k[j, a] + 0.5 * (u[i, a] * k[j, a] + k[i, a] * u[j, a])
            out[i, j] = acc
            out[j, i] = acc
    return out
