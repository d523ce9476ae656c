"""Small dense products by explicit loops (no BLAS): bit-reproducible across machines
and thread counts, and fast for the 3x3 to 12x12 blocks of the models."""

import numpy as np
from numba import njit


@njit(cache=True)
def mv(a, x):
    """Matrix-vector product ``a @ x``."""
    m, n = a.shape
    out = np.zeros(m)
    for i in range(m):
        s = 0.0
        for k in range(n):
            s += a[i, k] * x[k]
        out[i] = s
    return out


@njit(cache=True)
def mm(a, b):
    """Matrix-matrix product ``a @ b``."""
    m, n = a.shape
    p = b.shape[1]
    out = np.zeros((m, p))
    for i in range(m):
        for j in range(p):
            s = 0.0
            for k in range(n):
                s += a[i, k] * b[k, j]
            out[i, j] = s
    return out


@njit(cache=True)
def set_block(dst, r0, c0, m):
    """``dst[r0:r0+p, c0:c0+q] = m`` for (p, q) ``m``, in place."""
    for i in range(m.shape[0]):
        for j in range(m.shape[1]):
            dst[r0 + i, c0 + j] = m[i, j]


@njit(cache=True)
def add_block(dst, r0, c0, m):
    """``dst[r0:r0+p, c0:c0+q] += m`` for (p, q) ``m``, in place."""
    for i in range(m.shape[0]):
        for j in range(m.shape[1]):
            dst[r0 + i, c0 + j] += m[i, j]
