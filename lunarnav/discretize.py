"""Exact discretization of the structure-aware covariance models (onboard filter and LinCov).

Every covariance here is ordered ``[dynamic | Markov]``: the first ``nd`` states have
a dense linear dynamics block, the remaining ones are first-order Markov states with a
diagonal transition (docs/model_reference.md: exact discretization ``phi = exp(-dt/tau)``,
``q = sigma^2 (1 - phi^2)``). The navigation layout (12 dynamic + 69 Markov) and the
truth layout (15 + 69) of :mod:`lunarnav.states` already have that order; LinCov
permutes its augmented state into it.

The transition over one step of length ``dt`` with the continuous model

    d/dt [xd; xp] = [[F_dd, F_dp], [0, diag(lam)]] [xd; xp] + noise

is ``Phi = [[Phi_dd, Phi_dp], [0, diag(phi_p)]]`` with ``Phi_dd = expm(F_dd dt)`` and
``Phi_dp[:, j] = int_0^dt expm(F_dd (dt - s)) f_dp[:, j] exp(lam_j s) ds``, all exact for
a model held constant over the step; the dense-block process noise is exact too.
No full-matrix exponential is ever formed: only ``nd x nd`` series.

:func:`discretize`, :func:`discretize_multi` and :func:`discretize_many` give ``Phi`` and
the process noise of one step (one noise density, several, many steps at once), block by
independent block of ``F_dd``; :mod:`lunarnav.covariance` propagates and updates with them.
"""

import math

import numpy as np
from numba import njit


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
def nonzero_columns(f_dp):
    """Indices of the columns of ``f_dp`` (m, n) holding a nonzero entry."""
    nd, npar = f_dp.shape
    nz = np.empty(npar, dtype=np.int64)
    c = 0
    for j in range(npar):
        for i in range(nd):
            if f_dp[i, j] != 0.0:
                nz[c] = j
                c += 1
                break
    return nz[:c]


#: Scaling threshold and largest Taylor degree of :func:`discretize_multi`: the series run
#: on ``h = dt / 2^k`` with ``theta = (|F| + max |lam|) h <= _THETA``. Each block takes the
#: lowest degree ``N <= _N_TAYLOR`` whose truncation bounds at its own ``theta`` are within
#: those of ``_N_TAYLOR`` at ``_THETA`` (:func:`_degree`): ``theta^(N+1) / (N+1)! <=
#: _TOL_PHI ~ 2e-17`` for ``Phi`` and the coupling columns and, with noise (its series grows
#: as ``(2 F h)^n``), ``(2 theta)^(N+1) / (N+1)! <= _TOL_Q``.
_THETA = 0.5
_N_TAYLOR = 14
_TOL_PHI = _THETA ** (_N_TAYLOR + 1) / math.factorial(_N_TAYLOR + 1)
_TOL_Q = (2.0 * _THETA) ** (_N_TAYLOR + 1) / math.factorial(_N_TAYLOR + 1)


@njit(cache=True)
def _csr(a):
    """Compressed rows of a small dense matrix: (indptr, indices, values)."""
    n, m = a.shape
    ptr = np.zeros(n + 1, dtype=np.int64)
    ind = np.empty(n * m, dtype=np.int64)
    val = np.empty(n * m)
    c = 0
    for i in range(n):
        for j in range(m):
            if a[i, j] != 0.0:
                ind[c] = j
                val[c] = a[i, j]
                c += 1
        ptr[i + 1] = c
    return ptr, ind[:c], val[:c]


@njit(cache=True)
def _csr_left(ptr, ind, val, x, out):
    """``out = A @ x`` for ``A`` in compressed rows; ``x`` (n, p) rows contiguous."""
    n = ptr.size - 1
    p = x.shape[1]
    for i in range(n):
        for j in range(p):
            out[i, j] = 0.0
        for c in range(ptr[i], ptr[i + 1]):
            v = val[c]
            row = ind[c]
            for j in range(p):
                out[i, j] += v * x[row, j]


@njit(cache=True)
def _halvings(f, lam_max, dt):
    """``k`` and ``h = dt / 2^k`` with ``(|F|_inf + lam_max) h <= _THETA``."""
    x = (_inf_norm(f) + lam_max) * dt
    k = 0
    while x > _THETA:
        x *= 0.5
        k += 1
    return k, dt * 0.5 ** k


@njit(cache=True)
def _degree(theta, noise):
    """The lowest Taylor degree ``N <= _N_TAYLOR`` with ``theta^(N+1) / (N+1)! <= _TOL_PHI``
    and, if ``noise``, ``(2 theta)^(N+1) / (N+1)! <= _TOL_Q``."""
    n = 1
    a = theta * theta / 2.0                      # theta^(n+1) / (n+1)!
    b = 4.0 * a                                  # (2 theta)^(n+1) / (n+1)!
    while n < _N_TAYLOR and (a > _TOL_PHI or (noise and b > _TOL_Q)):
        n += 1
        a *= theta / (n + 1)
        b *= 2.0 * theta / (n + 1)
    return n


@njit(cache=True)
def _phi_series(ptr, ind, val_h, nd, deg):
    """``Phi(h) = sum_{n <= deg} a^n / n!`` with ``a = F h`` in compressed rows."""
    phi = np.eye(nd)
    term = np.eye(nd)
    tmp = np.empty((nd, nd))
    for n in range(1, deg + 1):
        inv_n = 1.0 / n
        _csr_left(ptr, ind, val_h, term, tmp)  # a^n / n! = a (a^(n-1) / (n-1)!) / n
        for i in range(nd):
            for j in range(nd):
                v = tmp[i, j] * inv_n
                term[i, j] = v
                phi[i, j] += v
    return phi


@njit(cache=True)
def _coupling_series(ptr, ind, val_h, t, shift, h, deg):
    """Coupling columns ``g_j = Gamma(F - lam_j I)(h) f_j``: the vector series of ``t``
    (nd, nc) = the columns ``f_j`` with the shifts ``lam_j h`` (nc,)."""
    nd, nc = t.shape
    t = t.copy()
    g = t * h
    at = np.empty((nd, nc))
    for n in range(1, deg + 1):
        inv_n = 1.0 / n
        _csr_left(ptr, ind, val_h, t, at)
        w = h / (n + 1)
        for i in range(nd):
            for jj in range(nc):
                v = (at[i, jj] - t[i, jj] * shift[jj]) * inv_n
                t[i, jj] = v
                g[i, jj] += v * w
    return g


@njit(cache=True)
def _noise_series(ptr, ind, val, s_stack, h, deg):
    """``Q_s(h) = sum_{n <= deg} h^{n+1} / (n+1)! m_n`` with ``m_0 = S_s``,
    ``m_n = F m_{n-1} + m_{n-1} F^T`` (symmetric), for every density of ``s_stack``."""
    ns, nd = s_stack.shape[0], s_stack.shape[1]
    tmp = np.empty((nd, nd))
    m = np.empty((ns, nd, nd))
    for s in range(ns):
        for i in range(nd):
            for j in range(nd):
                m[s, i, j] = 0.5 * (s_stack[s, i, j] + s_stack[s, j, i])
    q = m * h
    c = h
    for n in range(1, deg + 1):
        c *= h / (n + 1)
        for s in range(ns):
            ms = m[s]
            qs = q[s]
            _csr_left(ptr, ind, val, ms, tmp)    # F m; m F^T is its transpose
            for i in range(nd):
                for j in range(i, nd):
                    v = tmp[i, j] + tmp[j, i]
                    ms[i, j] = v
                    ms[j, i] = v
                    qs[i, j] += c * v
                    if j != i:
                        qs[j, i] += c * v
    return q


@njit(cache=True)
def _matmul(a, b, out):
    """``out = a @ b`` for small dense matrices (no allocation)."""
    n, l = a.shape
    p = b.shape[1]
    for i in range(n):
        for j in range(p):
            out[i, j] = 0.0
        for c in range(l):
            v = a[i, c]
            if v != 0.0:
                for j in range(p):
                    out[i, j] += v * b[c, j]


@njit(cache=True)
def _doublings(phi, g, shift, q, h, k):
    """``k`` doublings from ``h`` (in place): ``Phi(2h) = Phi(h)^2``,
    ``g_j(2h) = g_j(h) + exp(-lam_j h) Phi(h) g_j(h)``, ``Q(2h) = Q(h) + Phi(h) Q(h) Phi(h)^T``
    for ``phi`` (nd, nd), ``g`` (nd, nc) with ``shift = lam h`` (nc,) and ``q`` (ns, nd, nd)."""
    ns, nd = q.shape[0], phi.shape[0]
    nc = g.shape[1]
    tmp = np.empty((nd, max(nd, nc)))
    y = np.empty((nd, nd))
    decay = np.empty(nc)
    hl = h
    for _ in range(k):
        if nc > 0:
            for jj in range(nc):
                decay[jj] = np.exp(-shift[jj] * (hl / h))
            pg = tmp[:, :nc]
            _matmul(phi, g, pg)
            for i in range(nd):
                for jj in range(nc):
                    g[i, jj] += pg[i, jj] * decay[jj]
        for s in range(ns):
            qs = q[s]
            _matmul(phi, qs, y)              # Phi Q, then (Phi Q) Phi^T on and above the diagonal
            for i in range(nd):
                for j in range(i, nd):
                    acc = 0.0
                    for c in range(nd):
                        acc += y[i, c] * phi[j, c]
                    v = qs[i, j] + acc
                    qs[i, j] = v
                    qs[j, i] = v
        sq = tmp[:, :nd]
        _matmul(phi, phi, sq)
        phi[:, :] = sq
        hl *= 2.0


@njit(cache=True)
def _root(parent, i):
    while parent[i] != i:
        parent[i] = parent[parent[i]]
        i = parent[i]
    return i


@njit(cache=True)
def _components(f, s_live):
    """Connected components of the pattern of ``F + F^T`` and of every density in
    ``s_live``: ``(label (nd,), count)``, labelled in the order of their first state.

    ``F`` is block diagonal on them (after a permutation) and so is every density:
    ``Phi``, ``Q`` and the coupling columns decouple, block by block.
    """
    nd = f.shape[0]
    parent = np.arange(nd)
    for i in range(nd):
        for j in range(nd):
            nonzero = f[i, j] != 0.0
            for a in range(s_live.shape[0]):
                if s_live[a, i, j] != 0.0:
                    nonzero = True
            if nonzero:
                ri, rj = _root(parent, i), _root(parent, j)
                if ri != rj:
                    parent[max(ri, rj)] = min(ri, rj)
    label = -np.ones(nd, dtype=np.int64)
    count = 0
    for i in range(nd):
        r = _root(parent, i)
        if label[r] < 0:
            label[r] = count
            count += 1
        label[i] = label[r]
    return label, count


@njit(cache=True)
def _phi1(z):
    """``(e^z - 1) / z`` (1 at 0)."""
    return math.expm1(z) / z if z != 0.0 else 1.0


@njit(cache=True)
def _discretize_block(f, t, lam_c, s_live, dt):
    """Series and doublings of one block: ``Phi_dd`` (nd, nd), the coupling columns of
    ``t`` (nd, nc) with rates ``lam_c`` (nc,) times ``exp(lam dt)``, and the symmetric
    noise of every density of ``s_live`` (nl, nd, nd).

    A single state has the closed forms ``Phi = e^{f dt}``,
    ``g_j = t_j dt e^{lam_j dt} phi1((f - lam_j) dt)``, ``Q = S dt phi1(2 f dt)`` with
    ``phi1(z) = (e^z - 1) / z``. Columns of one rate that outnumber the block's states are
    carried as the block's ``Gamma(F - lam I)`` (an identity's columns) and multiplied
    into them at the end.
    """
    nd, nc = t.shape
    nl = s_live.shape[0]
    if nd == 1:
        fs = f[0, 0]
        phi = np.empty((1, 1))
        phi[0, 0] = math.exp(fs * dt)
        g = np.empty((1, nc))
        for jj in range(nc):
            g[0, jj] = t[0, jj] * dt * math.exp(lam_c[jj] * dt) * _phi1((fs - lam_c[jj]) * dt)
        q = np.empty((nl, 1, 1))
        for a in range(nl):
            q[a, 0, 0] = s_live[a, 0, 0] * dt * _phi1(2.0 * fs * dt)
        return phi, g, q
    lmax = 0.0
    for jj in range(nc):
        if abs(lam_c[jj]) > lmax:
            lmax = abs(lam_c[jj])
    k, h = _halvings(f, lmax, dt)
    deg = _degree((_inf_norm(f) + lmax) * h, nl > 0)
    # the series' columns: per rate, its columns of t, or the identity when they outnumber nd
    rate = np.empty(nc)
    n_rates = 0
    of = np.empty(nc, dtype=np.int64)
    for jj in range(nc):
        r = -1
        for u in range(n_rates):
            if rate[u] == lam_c[jj]:
                r = u
                break
        if r < 0:
            r = n_rates
            rate[r] = lam_c[jj]
            n_rates += 1
        of[jj] = r
    count = np.zeros(n_rates, dtype=np.int64)
    for jj in range(nc):
        count[of[jj]] += 1
    width = 0
    start = np.empty(n_rates, dtype=np.int64)
    for u in range(n_rates):
        start[u] = width
        width += nd if count[u] > nd else count[u]
    tb = np.zeros((nd, width))
    shift = np.empty(width)
    used = np.zeros(n_rates, dtype=np.int64)
    col = np.empty(nc, dtype=np.int64)          # the series column of t's column (matrix: -1)
    for jj in range(nc):
        u = of[jj]
        if count[u] > nd:
            col[jj] = -1
        else:
            c = start[u] + used[u]
            used[u] += 1
            col[jj] = c
            for i in range(nd):
                tb[i, c] = t[i, jj]
    for u in range(n_rates):
        w = nd if count[u] > nd else count[u]
        for c in range(start[u], start[u] + w):
            shift[c] = rate[u] * h
        if count[u] > nd:
            for i in range(nd):
                tb[i, start[u] + i] = 1.0
    ptr, ind, val = _csr(f)
    val_h = val * h                            # a = F h in compressed rows
    phi = _phi_series(ptr, ind, val_h, nd, deg)
    gb = _coupling_series(ptr, ind, val_h, tb, shift, h, deg)
    q = _noise_series(ptr, ind, val, s_live, h, deg)
    _doublings(phi, gb, shift, q, h, k)
    g = np.empty((nd, nc))
    for jj in range(nc):
        u = of[jj]
        e = np.exp(lam_c[jj] * dt)
        if col[jj] >= 0:
            for i in range(nd):
                g[i, jj] = gb[i, col[jj]] * e
        else:                                   # Gamma_u t_j
            s0 = start[u]
            for i in range(nd):
                acc = 0.0
                for l in range(nd):
                    acc += gb[i, s0 + l] * t[l, jj]
                g[i, jj] = acc * e
    return phi, g, q


@njit(cache=True, nogil=True)
def _discretize_into(f, fdp, lam, s_stack, dt, phi, phi_dp, phi_p, q_stack):
    """:func:`discretize_multi` into zeroed outputs ``phi`` (nd, nd), ``phi_dp`` (nd, np),
    ``phi_p`` (np,) and ``q_stack`` (ns, nd, nd)."""
    nd = f.shape[0]
    npar = fdp.shape[1]
    ns = s_stack.shape[0]
    # a zero density has zero noise: only the nonzero ones go through the series
    live = np.zeros(ns, dtype=np.int64)
    nl = 0
    for s in range(ns):
        hit = False
        for i in range(nd):
            for j in range(nd):
                if s_stack[s, i, j] != 0.0:
                    hit = True
                    break
            if hit:
                break
        if hit:
            live[nl] = s
            nl += 1
    s_live = np.empty((nl, nd, nd))
    for a in range(nl):
        s_live[a] = s_stack[live[a]]
    label, n_blocks = _components(f, s_live)
    rows = np.empty(nd, dtype=np.int64)
    cols = np.empty(npar, dtype=np.int64)
    dens = np.empty(nl, dtype=np.int64)
    for blk in range(n_blocks):
        m = 0
        for i in range(nd):
            if label[i] == blk:
                rows[m] = i
                m += 1
        nc = 0
        for j in range(npar):
            for a in range(m):
                if fdp[rows[a], j] != 0.0:
                    cols[nc] = j
                    nc += 1
                    break
        nb = 0
        for a in range(nl):
            for i in range(m):
                for j in range(m):
                    if s_live[a, rows[i], rows[j]] != 0.0 and (nb == 0 or dens[nb - 1] != a):
                        dens[nb] = a
                        nb += 1
        zero = nc == 0 and nb == 0
        for i in range(m):
            for j in range(m):
                if f[rows[i], rows[j]] != 0.0:
                    zero = False
        if zero:                               # no dynamics, input or noise: Phi = I
            for i in range(m):
                phi[rows[i], rows[i]] = 1.0
            continue
        fb = np.empty((m, m))
        for i in range(m):
            for j in range(m):
                fb[i, j] = f[rows[i], rows[j]]
        t = np.empty((m, nc))
        lam_c = np.empty(nc)
        for jj in range(nc):
            lam_c[jj] = lam[cols[jj]]
            for i in range(m):
                t[i, jj] = fdp[rows[i], cols[jj]]
        sb = np.empty((nb, m, m))
        for b in range(nb):
            for i in range(m):
                for j in range(m):
                    sb[b, i, j] = s_live[dens[b], rows[i], rows[j]]
        pb, gb, qb = _discretize_block(fb, t, lam_c, sb, dt)
        for i in range(m):
            for j in range(m):
                phi[rows[i], rows[j]] = pb[i, j]
            for jj in range(nc):
                phi_dp[rows[i], cols[jj]] = gb[i, jj]
        for b in range(nb):
            s = live[dens[b]]
            for i in range(m):
                for j in range(m):
                    q_stack[s, rows[i], rows[j]] = qb[b, i, j]
    for j in range(npar):
        phi_p[j] = np.exp(lam[j] * dt)


@njit(cache=True)
def discretize_multi(f_dd, f_dp, lam, s_stack, dt):
    """:func:`discretize` for several noise densities sharing one model (one Taylor pass).

    The dynamic states split into the connected components of the patterns of ``F_dd``
    and of the densities (:func:`_components`); ``F_dd`` and every density are block
    diagonal on them, so each block is discretized on its own (exactly the same
    ``Phi``, ``Q`` and coupling columns, at a fraction of the cost: the high trajectory's
    27 dynamic states fall into 5 to 10 blocks of at most 21). A block without dynamics,
    inputs or noise is the identity; a single state has closed forms. Per larger block,
    the series of ``Phi_dd`` on ``h = dt / 2^k`` (:func:`_phi_series`), the coupling
    columns (:func:`_coupling_series`) and every
    ``Q_dd[s] = int_0^h e^{Fu} S[s] e^{F^T u} du`` (:func:`_noise_series`) use products by
    the sparse ``F h`` only, to the block's degree (:func:`_degree`); the ``k`` doublings
    reuse each ``Phi(h 2^i)`` for all of them (:func:`_doublings`). The coupling column
    of a Markov state of rate ``lam_j`` is ``exp(lam_j dt) Gamma(F - lam_j I) f_dp[:, j]``,
    evaluated as a vector series (shift ``lam_j h`` per column) and doubled with
    ``Gamma_j(2h) = Gamma_j(h) + exp(-lam_j h) Phi(h) Gamma_j(h)``; only the columns of
    ``f_dp`` nonzero on the block are computed, and the columns of one rate share one
    ``Gamma`` where they outnumber the block's states. ``k`` makes
    ``(|F| + max |lam_j|) h <= 1/2`` on the block so that every shifted series converges
    as fast as the plain one (degree at most 14).

    Parameters
    ----------
    f_dd : (nd, nd) dense dynamics block
    f_dp : (nd, np) coupling of the Markov states into the dynamic states
    lam : (np,) Markov decay rates (``-1/tau``; 0 for random constants)
    s_stack : (ns, nd, nd) white-noise spectral densities driving the dynamic states
    dt : step (s)

    Returns
    -------
    phi_dd (nd, nd), phi_dp (nd, np), phi_p (np,), q_stack (ns, nd, nd)
    """
    nd = f_dd.shape[0]
    npar = f_dp.shape[1]
    ns = s_stack.shape[0]
    phi = np.zeros((nd, nd))
    phi_dp = np.zeros((nd, npar))
    phi_p = np.empty(npar)
    q_stack = np.zeros((ns, nd, nd))
    _discretize_into(np.ascontiguousarray(f_dd), np.ascontiguousarray(f_dp), lam, s_stack, dt,
                     phi, phi_dp, phi_p, q_stack)
    return phi, phi_dp, phi_p, q_stack


@njit(cache=True, nogil=True)
def discretize_many(f_dd, f_dp, lam, s_stack, dt):
    """:func:`discretize_multi` of ``n`` models at once (every input and output stacked
    on a leading axis of length ``n``; ``dt`` (n,) s)."""
    n, nd, npar, ns = f_dd.shape[0], f_dd.shape[1], f_dp.shape[2], s_stack.shape[1]
    phi = np.zeros((n, nd, nd))
    phi_dp = np.zeros((n, nd, npar))
    phi_p = np.empty((n, npar))
    q = np.zeros((n, ns, nd, nd))
    for k in range(n):
        _discretize_into(np.ascontiguousarray(f_dd[k]), np.ascontiguousarray(f_dp[k]), lam[k],
                         s_stack[k], dt[k], phi[k], phi_dp[k], phi_p[k], q[k])
    return phi, phi_dp, phi_p, q


@njit(cache=True)
def discretize(f_dd, f_dp, lam, s_dd, dt):
    """Discrete transition and process noise of the ``[dynamic | Markov]`` model.

    ``Phi_dd``, the coupling block and the dense-block noise
    ``Q_dd = int_0^dt e^{Fu} S e^{F^T u} du`` come from one Taylor pass on ``dt / 2^k``
    followed by ``k`` doublings (``Phi(2h) = Phi(h)^2``,
    ``Q(2h) = Q(h) + Phi(h) Q(h) Phi(h)^T``): only ``nd x nd`` products
    (:func:`discretize_multi`). The coupling block is exact: the column of a Markov state
    with rate ``lam`` is ``exp(lam dt) Gamma(F - lam I) f_dp[:, j]``.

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
    s3 = np.empty((1, nd, nd))
    s3[0] = s_dd
    phi, phi_dp, phi_p, q = discretize_multi(f_dd, f_dp, lam, s3, dt)
    return phi, phi_dp, phi_p, q[0]
