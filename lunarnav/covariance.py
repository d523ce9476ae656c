"""Structure-aware covariance kernels shared by the onboard filter and LinCov.

Every covariance here is ordered ``[dynamic | Markov]`` (a dense dynamics block, then
first-order Markov states with a diagonal transition), as :mod:`lunarnav.discretize` describes.

The discretization is in :mod:`lunarnav.discretize` (re-exported here); this module
propagates (:func:`propagate`, the sensitivities' :func:`psi_propagate`), updates
(:func:`joseph_update_inplace`, :func:`kalman_update_inplace`, :func:`psi_update`) and
carries the budget's stacks of contributions, which call the single-covariance kernels.
"""

import numpy as np
from numba import njit

from lunarnav.discretize import _csr, nonzero_columns


@njit(cache=True)
def markov_q(phi_p, var_p):
    """Exact discrete driving-noise variance of Markov states: ``var (1 - phi^2)``."""
    return var_p * (1.0 - phi_p * phi_p)


@njit(cache=True)
def propagate(p, nd, phi_dd, phi_dp, phi_p, q_dd, q_p):
    """``P <- Phi P Phi^T + Q`` for the ``[dynamic | Markov]`` structure (in place).

    With ``Phi = [[A, B], [0, diag(phi_p)]]`` the dynamic rows ``X = A P_d. + B P_p.``
    (nd, n) take one pass over the nonzeros of ``A`` and ``B`` (the discretization leaves
    ``A`` block diagonal and ``B`` nonzero on its blocks' rows only), then
    ``P_dd <- X_d A^T + X_p B^T + q_dd``, ``P_dp <- X_p diag(phi_p)`` and
    ``P_pp <- diag(phi_p) P_pp diag(phi_p) + diag(q_p)``. Cost ``O(n (nnz(A) + nnz(B)))``
    instead of ``O(n^3)``; ``Q = blockdiag(q_dd, diag(q_p))``. ``n = nd + phi_p.size``: a
    larger array's leading ``n x n`` block (a budget source's active set in its slot) is
    propagated in place, rows contiguous.
    """
    a_ptr, a_ind, a_val = _csr(phi_dd)
    b_ptr, b_ind, b_val = _csr(phi_dp)
    _propagate_rows(p, nd, a_ptr, a_ind, a_val, b_ptr, b_ind, b_val, phi_p, q_dd, q_p)


@njit(cache=True)
def _propagate_rows(p, nd, a_ptr, a_ind, a_val, b_ptr, b_ind, b_val, phi_p, q_dd, q_p):
    """:func:`propagate` with ``Phi_dd`` and ``Phi_dp`` in compressed rows.

    ``X = A P_d. + B P_p.`` row by row, four rows of ``P`` per pass over a row of ``X``;
    ``P_dd = X_d A^T + X_p B^T + Q`` column by column, all rows at once. Each entry is
    summed in the same order as one term at a time (the same result, bit for bit), with
    fewer passes over memory and independent sums side by side.
    """
    npar = phi_p.size
    n = nd + npar
    x = np.zeros((nd, n))
    rr = np.empty(n, dtype=np.int64)
    vv = np.empty(n)
    for i in range(nd):
        xi = x[i]
        cnt = 0                                # the rows of P this row of X sums, in order
        for c in range(a_ptr[i], a_ptr[i + 1]):
            rr[cnt] = a_ind[c]
            vv[cnt] = a_val[c]
            cnt += 1
        for c in range(b_ptr[i], b_ptr[i + 1]):
            rr[cnt] = nd + b_ind[c]
            vv[cnt] = b_val[c]
            cnt += 1
        c = 0
        while c + 4 <= cnt:
            v0, v1, v2, v3 = vv[c], vv[c + 1], vv[c + 2], vv[c + 3]
            r0, r1, r2, r3 = p[rr[c]], p[rr[c + 1]], p[rr[c + 2]], p[rr[c + 3]]
            for j in range(n):
                xi[j] = xi[j] + v0 * r0[j] + v1 * r1[j] + v2 * r2[j] + v3 * r3[j]
            c += 4
        while c < cnt:
            v0 = vv[c]
            r0 = p[rr[c]]
            for j in range(n):
                xi[j] += v0 * r0[j]
            c += 1
    new_dd = np.empty((nd, nd))
    col = np.empty(nd)
    for j in range(nd):
        for i in range(nd):
            col[i] = q_dd[i, j]
        for c in range(a_ptr[j], a_ptr[j + 1]):
            k = a_ind[c]
            v = a_val[c]
            for i in range(nd):
                col[i] += x[i, k] * v
        for c in range(b_ptr[j], b_ptr[j + 1]):
            k = nd + b_ind[c]
            v = b_val[c]
            for i in range(nd):
                col[i] += x[i, k] * v
        for i in range(nd):
            new_dd[i, j] = col[i]
    for i in range(npar):                  # (fi fj) p_ij: exactly symmetric
        fi = phi_p[i]
        row = p[nd + i]
        for j in range(npar):
            row[nd + j] *= fi * phi_p[j]
        row[nd + i] += q_p[i]
        for j in range(nd):
            row[j] = x[j, nd + i] * fi
    for i in range(nd):
        row = p[i]
        for j in range(i, nd):
            v = new_dd[i, j]
            row[j] = v
            p[j, i] = v
        for j in range(npar):
            row[nd + j] = x[i, nd + j] * phi_p[j]


@njit(cache=True)
def innovation_products(p, h, r):
    """``W = H P`` and ``H P H^T + R`` from the nonzero columns of ``H`` only.

    Parameters
    ----------
    p : (n, n) symmetric covariance (or an array whose leading n x n block is one);
    h : (m, n) measurement matrix; r : (m, m) noise

    Returns
    -------
    w (m, n), hw (m, m); ``W^T`` is the numerator ``P H^T`` of the gain (eq. 62).
    """
    n = h.shape[1]
    m = h.shape[0]
    cols = nonzero_columns(h)
    w = np.zeros((m, n))
    for a in range(m):
        for c in cols:
            hv = h[a, c]
            if hv != 0.0:
                for j in range(n):
                    w[a, j] += hv * p[c, j]
    hw = np.empty((m, m))
    for a in range(m):
        for b in range(m):
            acc = r[a, b]
            for c in cols:
                acc += w[a, c] * h[b, c]
            hw[a, b] = acc
    return w, hw


@njit(cache=True)
def joseph_apply(p, k, w, hw):
    """Joseph-form update (eq. 61) of ``p`` in place, given ``W`` and ``H P H^T + R``.

    ``(I - K H) P (I - K H)^T + K R K^T = P - K W - W^T K^T + K (H P H^T + R) K^T``,
    valid for any gain. With ``U = K (H P H^T + R)`` only the rows and columns of ``P``
    where ``K`` is nonzero change: ``P_ij += -K_i W_j - W_i K_j + (U_i K_j + K_i U_j) / 2``.
    Cost ``O(m n nk)`` with ``nk`` the nonzero rows of ``K``.

    Parameters
    ----------
    p : (n, n) symmetric covariance, updated in place (any memory layout)
    k : (n, m) gain; w : (m, n) ``H P``; hw : (m, m) ``H P H^T + R``
    (:func:`innovation_products`)
    """
    n, m = k.shape
    rows = nonzero_columns(k.T)
    nk = rows.size
    kr = np.empty((nk, m))
    for ii in range(nk):
        for a in range(m):
            kr[ii, a] = k[rows[ii], a]
    u = np.zeros((nk, m))                 # K (H P H^T + R) on the gain's rows
    for ii in range(nk):
        for a in range(m):
            v = kr[ii, a]
            for b in range(m):
                u[ii, b] += v * hw[a, b]
    d = np.zeros((nk, n))                 # -K_i W_j
    for ii in range(nk):
        for a in range(m):
            kv = kr[ii, a]
            if kv != 0.0:
                for j in range(n):
                    d[ii, j] -= kv * w[a, j]
    in_k = np.zeros(n, dtype=np.bool_)
    for ii in range(nk):
        in_k[rows[ii]] = True
    for ii in range(nk):
        i = rows[ii]
        for jj in range(ii, nk):
            j = rows[jj]
            e = 0.0
            for a in range(m):
                e += 0.5 * (u[ii, a] * kr[jj, a] + kr[ii, a] * u[jj, a])
            v = p[i, j] + (d[ii, j] + d[jj, i] + e)
            p[i, j] = v
            p[j, i] = v
        for j in range(n):
            if not in_k[j]:
                v = p[i, j] + d[ii, j]
                p[i, j] = v
                p[j, i] = v


@njit(cache=True)
def joseph_update_inplace(p, k, h, r):
    """``P <- (I - K H) P (I - K H)^T + K R K^T`` (eq. 61) in place, for any gain.

    Exploits the zero columns of ``H`` and the zero rows of ``K``
    (:func:`innovation_products`, :func:`joseph_apply`).

    Parameters
    ----------
    p : (n, n) symmetric covariance, updated in place (any memory layout; or an array whose
        leading n x n block is one)
    k : (n, m) gain; h : (m, n) measurement matrix; r : (m, m) noise covariance
    """
    w, hw = innovation_products(p, h, r)
    joseph_apply(p, k, w, hw)


@njit(cache=True)
def cholesky_solve_rows(s, b):
    """Solve ``s X = b`` for a small SPD ``s`` (m, m) and ``b`` (m, n) by Cholesky.

    Returns ``X`` (m, n), or an all-NaN array when ``s`` is not positive definite.
    """
    m = s.shape[0]
    n = b.shape[1]
    low = np.zeros((m, m))
    x = np.empty((m, n))
    for i in range(m):
        for j in range(i + 1):
            acc = s[i, j]
            for k in range(j):
                acc -= low[i, k] * low[j, k]
            if i == j:
                if not acc > 0.0:
                    x[:, :] = np.nan
                    return x
                low[i, i] = np.sqrt(acc)
            else:
                low[i, j] = acc / low[j, j]
    for c in range(n):
        for i in range(m):  # forward: L y = b
            acc = b[i, c]
            for k in range(i):
                acc -= low[i, k] * x[k, c]
            x[i, c] = acc / low[i, i]
        for i in range(m - 1, -1, -1):  # backward: L^T x = y
            acc = x[i, c]
            for k in range(i + 1, m):
                acc -= low[k, i] * x[k, c]
            x[i, c] = acc / low[i, i]
    return x


@njit(cache=True)
def kalman_update_inplace(p, h, r):
    """The filter's measurement update of ``p`` in place; returns the gain ``K`` (n, m).

    ``W = H P`` and ``S = H P H^T + R`` from the nonzero columns of ``H``
    (:func:`innovation_products`), ``K = W^T S^-1`` by Cholesky
    (:func:`cholesky_solve_rows`) and the Joseph form (:func:`joseph_apply`): the
    onboard filter's own steps (:func:`flight_sw.ekf.ekf_update_inplace`), without the
    state. An ``S`` that is not positive definite gives an all-NaN gain.
    """
    w, hw = innovation_products(p, h, r)
    s = 0.5 * (hw + hw.T)
    k = np.ascontiguousarray(cholesky_solve_rows(s, w).T)
    joseph_apply(p, k, w, hw)
    return k


@njit(cache=True)
def joseph_update(p, k, h, r):
    """:func:`joseph_update_inplace` on a copy: returns the new (n, n) covariance."""
    out = p.copy()
    joseph_update_inplace(out, k, h, r)
    return out


@njit(cache=True)
def psi_propagate(psi, nd, phi_dd, phi_dp, phi_p):
    """Sensitivity of the state to random constants: ``Psi <- Phi Psi`` (in place).

    ``psi`` (n, k) in ``[dynamic | Markov]`` order; the covariance they carry is
    ``Psi C0 Psi^T``. Cost ``O(nd k (nd + c))``.
    """
    n, kc = psi.shape
    npar = n - nd
    nz = nonzero_columns(phi_dp)
    new_d = np.zeros((nd, kc))
    for i in range(nd):
        for l in range(nd):
            a = phi_dd[i, l]
            if a != 0.0:
                for j in range(kc):
                    new_d[i, j] += a * psi[l, j]
        for jj in range(nz.size):
            a = phi_dp[i, nz[jj]]
            if a != 0.0:
                src = nd + nz[jj]
                for j in range(kc):
                    new_d[i, j] += a * psi[src, j]
    for i in range(npar):
        f = phi_p[i]
        for j in range(kc):
            psi[nd + i, j] *= f
    for i in range(nd):
        for j in range(kc):
            psi[i, j] = new_d[i, j]


@njit(cache=True)
def psi_update(psi, k, h):
    """``Psi <- (I - K H) Psi`` (in place): a measurement update without measurement noise."""
    n, kc = psi.shape
    m = h.shape[0]
    hp = np.zeros((m, kc))
    for a in range(m):
        for l in range(n):
            hv = h[a, l]
            if hv != 0.0:
                for j in range(kc):
                    hp[a, j] += hv * psi[l, j]
    for i in range(n):
        for a in range(m):
            kv = k[i, a]
            if kv != 0.0:
                for j in range(kc):
                    psi[i, j] -= kv * hp[a, j]


# ---------------------------------------------------------------- stacks of contributions
# An error budget carries one covariance per source. Each is kept on its own active set:
# ``idx[s, :na[s]]`` (sorted, [dynamic | Markov]) are the states where source ``s`` may be
# nonzero, ``cs[s, :na[s], :na[s]]`` its covariance on them and ``pos[s]`` the inverse map
# (-1 outside). The active dynamic states are all ``nd`` or none. A kernel that would make
# a source nonzero outside its set leaves that source untouched and raises its flag; the
# caller then widens the set and calls again for the flagged sources only.


@njit(cache=True)
def _count_dynamic(idx, n_s, nd):
    c = 0
    for a in range(n_s):
        if idx[a] < nd:
            c += 1
    return c


@njit(cache=True)
def propagate_stack(cs, idx, na, pos, todo, nd, phi_dd, phi_dp, phi_p, q_stack, qsel, q_p, pmask,
                    flags):
    """:func:`propagate` for every source ``s`` with ``todo[s]``.

    ``q_stack[qsel[s]]`` is the source's dense-block noise (``qsel[s] < 0``: none) and
    ``q_p * pmask[s]`` its Markov driving noise. ``flags[s] = 1`` (and no change) when the
    step would reach states outside the source's active set.
    """
    n_src = cs.shape[0]
    npar = phi_p.size
    a_ptr, a_ind, a_val = _csr(phi_dd)
    b_ptr = np.zeros(nd + 1, dtype=np.int64)
    b_ind = np.empty(nd * npar, dtype=np.int64)
    b_val = np.empty(nd * npar)
    q_zero = np.zeros((nd, nd))
    for s in range(n_src):
        flags[s] = 0
        if not todo[s]:
            continue
        n_s = na[s]
        ndyn = _count_dynamic(idx[s], n_s, nd)
        grow = False
        for j in range(npar):
            if q_p[j] * pmask[s, j] != 0.0 and pos[s, nd + j] < 0:
                grow = True
        if ndyn == 0:
            qs = qsel[s]
            if qs >= 0:
                for i in range(nd):
                    for j in range(nd):
                        if q_stack[qs, i, j] != 0.0:
                            grow = True
            for a in range(n_s):
                col = idx[s, a] - nd
                for i in range(nd):
                    if phi_dp[i, col] != 0.0:
                        grow = True
        if grow:
            flags[s] = 1
            continue
        nm = n_s - ndyn
        ph = np.empty(nm)
        qp = np.empty(nm)
        for a in range(nm):
            col = idx[s, ndyn + a] - nd
            ph[a] = phi_p[col]
            qp[a] = q_p[col] * pmask[s, col]
        view = cs[s]                     # its leading n_s x n_s block, rows contiguous
        if ndyn == 0:
            for a in range(nm):
                for b in range(nm):
                    view[a, b] = ph[a] * view[a, b] * ph[b]
                view[a, a] += qp[a]
            continue
        c = 0                            # Phi_dp on the source's Markov states, compressed
        for i in range(nd):
            for a in range(nm):
                v = phi_dp[i, idx[s, nd + a] - nd]
                if v != 0.0:
                    b_ind[c] = a
                    b_val[c] = v
                    c += 1
            b_ptr[i + 1] = c
        _propagate_rows(view, nd, a_ptr, a_ind, a_val, b_ptr, b_ind[:c], b_val[:c], ph,
                        q_stack[qsel[s]] if qsel[s] >= 0 else q_zero, qp)


@njit(cache=True)
def joseph_stack(cs, idx, na, pos, todo, k, h, r, r_on, flags):
    """:func:`joseph_update_inplace` for every source ``s`` with ``todo[s]``.

    The source sees the measurement noise ``r`` when ``r_on[s]``, none otherwise.
    ``flags[s] = 1`` (and no change) when the update would reach states outside its set.
    """
    n_src = cs.shape[0]
    n, m = k.shape
    krows = nonzero_columns(k.T)
    for s in range(n_src):
        flags[s] = 0
        if not todo[s]:
            continue
        n_s = na[s]
        touched = r_on[s]
        hl = np.zeros((m, n_s))
        for a in range(n_s):
            for b in range(m):
                hv = h[b, idx[s, a]]
                hl[b, a] = hv
                if hv != 0.0:
                    touched = True
        if not touched:
            continue
        grow = False
        for ii in range(krows.size):
            if pos[s, krows[ii]] < 0:
                grow = True
        if grow:
            flags[s] = 1
            continue
        kl = np.empty((n_s, m))
        for a in range(n_s):
            for b in range(m):
                kl[a, b] = k[idx[s, a], b]
        rs = np.zeros((m, m))
        if r_on[s]:
            rs[:, :] = r
        joseph_update_inplace(cs[s], kl, hl, rs)     # the leading n_s x n_s block


@njit(cache=True)
def select_stack(cs, pos, cols, sel):
    """``S C_s S^T`` (n_src, no, no) of every source, for a selector ``S`` whose nonzero
    columns are ``cols`` (int, (nc,)) and ``sel`` (no, nc) its columns there.

    ``S`` has a few nonzeros per row: ``(S C S^T)_ij = sum_ab S_ia S_jb C_ab`` over them
    only (cost ``O(no^2 r^2)`` per source, ``r`` nonzeros per row of ``S``)."""
    n_src = cs.shape[0]
    no = sel.shape[0]
    ptr, ind, val = _csr(sel)
    out = np.zeros((n_src, no, no))
    for s in range(n_src):
        for i in range(no):
            for j in range(i, no):
                acc = 0.0
                for a in range(ptr[i], ptr[i + 1]):
                    pa = pos[s, cols[ind[a]]]
                    if pa < 0:
                        continue
                    va = val[a]
                    for b in range(ptr[j], ptr[j + 1]):
                        pb = pos[s, cols[ind[b]]]
                        if pb >= 0:
                            acc += va * val[b] * 0.5 * (cs[s, pa, pb] + cs[s, pb, pa])
                out[s, i, j] = acc
                out[s, j, i] = acc
    return out


@njit(cache=True)
def select_blocks(psi, cols, sel, c0, ranges):
    """``S Psi_g C0_g Psi_g^T S^T`` (n_g, no, no) for column groups of a sensitivity matrix.

    ``psi`` (n, k); group ``g`` owns the columns ``ranges[g, 0]:ranges[g, 1]`` and ``c0``
    (k, k) is block diagonal with its blocks on those ranges; ``cols``/``sel`` as in
    :func:`select_stack` (``S Psi`` from the few nonzeros of each row of ``S``).
    """
    no = sel.shape[0]
    kc = psi.shape[1]
    ptr, ind, val = _csr(sel)
    x = np.zeros((no, kc))
    for i in range(no):
        for a in range(ptr[i], ptr[i + 1]):
            v = val[a]
            row = cols[ind[a]]
            for j in range(kc):
                x[i, j] += v * psi[row, j]
    ng = ranges.shape[0]
    out = np.zeros((ng, no, no))
    for g in range(ng):
        a0, a1 = ranges[g, 0], ranges[g, 1]
        if a1 <= a0:
            continue
        y = np.zeros((no, a1 - a0))              # S Psi_g C0_g
        for i in range(no):
            for c in range(a0, a1):
                xv = x[i, c]
                if xv != 0.0:
                    for d in range(a0, a1):
                        y[i, d - a0] += xv * c0[c, d]
        for i in range(no):
            for j in range(i, no):
                e1 = 0.0
                e2 = 0.0
                for d in range(a0, a1):
                    e1 += y[i, d - a0] * x[j, d]
                    e2 += y[j, d - a0] * x[i, d]
                v = 0.5 * (e1 + e2)
                out[g, i, j] = v
                out[g, j, i] = v
    return out


@njit(cache=True)
def density_stack(b, s, group, n_groups):
    """``S[g] = sum_{c in g} s_c b_c b_c^T`` (n_groups, n, n): white-noise densities of
    column groups of an input matrix ``b`` (n, m) with intensities ``s`` (m,);
    ``group[c] < 0`` leaves column ``c`` out."""
    n, m = b.shape
    out = np.zeros((n_groups, n, n))
    for c in range(m):
        g = group[c]
        if g < 0 or s[c] == 0.0:
            continue
        for i in range(n):
            bi = b[i, c] * s[c]
            if bi == 0.0:
                continue
            for j in range(n):
                out[g, i, j] += bi * b[j, c]
    return out


@njit(cache=True)
def csr_rows(a):
    """Compressed rows (indptr, indices, values) of a sparse selector matrix."""
    return _csr(np.ascontiguousarray(a))


@njit(cache=True)
def select_sparse(c, ptr, ind, val):
    """``S C S^T`` for a selector ``S`` given by its compressed rows (:func:`csr_rows`).

    Cost ``O(no^2 r^2)`` with ``r`` the nonzeros per row of ``S`` (the error selectors
    have one to four), independent of the size of ``C``.
    """
    no = ptr.size - 1
    out = np.empty((no, no))
    for i in range(no):
        for j in range(i, no):
            acc = 0.0
            for a in range(ptr[i], ptr[i + 1]):
                ra = ind[a]
                va = val[a]
                for b in range(ptr[j], ptr[j + 1]):
                    acc += va * val[b] * c[ra, ind[b]]
            out[i, j] = acc
            out[j, i] = acc
    return out
