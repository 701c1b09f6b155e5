"""Compiled elementwise parts of the Gauss-Newton point-to-plane iteration (numba): the moved
source points and, with Huber weights, the Jacobian rows, their weighted copies and the
residuals, each in one pass instead of a dozen numpy calls on a few hundred points.

Only elementwise IEEE arithmetic is compiled, in the order numpy evaluates the same expressions
(numba does not contract a product and a sum into a fused multiply-add without ``fastmath``), so
every value is bit for bit numpy's (tests/test_icp2d.py compares them); the reductions — the
error's sum, the residual's ``einsum`` and the normal equations' products — stay numpy's own.
Imported on the first registration, so that importing the matchers does not import numba.
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True, nogil=True)
def transform(c, s, tx, ty, src_x, src_y):  # pragma: no cover - compiled; tested via register
    """(N, 2) points ``[c·x − s·y + tx, s·x + c·y + ty]``, as numpy's ``c * src_x - s * src_y +
    tx`` (and the second column) evaluates them."""
    n = src_x.shape[0]
    out = np.empty((n, 2))
    for i in range(n):
        out[i, 0] = (c * src_x[i] - s * src_y[i]) + tx
        out[i, 1] = (s * src_x[i] + c * src_y[i]) + ty
    return out


@numba.njit(cache=True, nogil=True)
def p2pl_huber_rows(moved, d, n, res, scale, x0, x1):  # pragma: no cover - compiled; tested
    """Huber weights w = min(1, scale / max(res, 1e-12)), the Jacobian rows J = [n_x, n_y,
    n_x a + n_y b] (a = x1 − moved_y, b = moved_x − x0), J·w and the residuals
    r = n_x d_x + n_y d_y: ``(jac, jw, r)`` as the numpy expressions of the matcher give them."""
    m = moved.shape[0]
    jac = np.empty((m, 3))
    jw = np.empty((m, 3))
    r = np.empty(m)
    for i in range(m):
        ri = res[i]
        floor = ri if (ri > 1e-12 or ri != ri) else 1e-12  # np.maximum(res, 1e-12), NaN kept
        q = scale / floor
        w = 1.0 if q >= 1.0 else q  # np.minimum(1.0, q) (NaN kept: the comparison is False)
        n0 = n[i, 0]
        n1 = n[i, 1]
        a = x1 - moved[i, 1]
        b = moved[i, 0] - x0
        r[i] = n0 * d[i, 0] + n1 * d[i, 1]
        j2 = n0 * a + n1 * b
        jac[i, 0] = n0
        jac[i, 1] = n1
        jac[i, 2] = j2
        jw[i, 0] = n0 * w
        jw[i, 1] = n1 * w
        jw[i, 2] = j2 * w
    return jac, jw, r
