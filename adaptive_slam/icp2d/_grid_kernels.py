"""Compiled kernels of :class:`~adaptive_slam.icp2d.correlative.LikelihoodGrid` (numba): the
likelihood field of a band of cells, the same field bit for bit as by scipy's
``distance_transform_edt`` (tests/test_icp2d.py compares them), in a fraction of the time.
Imported on the first grid, so that importing the matchers does not import numba.

The field needs each cell's squared distance k (in cells, an integer) to the nearest target cell
only up to reach²; it is read from a table of exp(−d²/2σ²) at every k ≤ reach² (0 beyond). The
exact squared Euclidean distance transform is taken in two separable passes (the column
distance, capped; then the lower envelope of parabolas along each row, Felzenszwalb &
Huttenlocher 2012) in integer arithmetic, so every k ≤ reach² is exact and every larger one stays
above reach².
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True, nogil=True)
def field_band(occ, table, cap, fine, r0, c0):  # pragma: no cover - compiled; tested via the grid
    """``fine[r0 + i, c0 + j] = table[min(k(i, j), len(table) - 1)]`` for every cell of ``occ``
    (bool (H, W), False at target cells), k the squared distance in cells to the nearest target
    cell; ``cap``² must exceed ``len(table) - 1``."""
    h, w = occ.shape
    kmax = table.shape[0] - 1
    g = np.empty((h, w), np.int64)
    # vertical distance to the nearest target cell of the column, capped at cap: down, then up
    for j in range(w):
        g[0, j] = 0 if not occ[0, j] else cap
    for i in range(1, h):
        for j in range(w):
            if not occ[i, j]:
                g[i, j] = 0
            else:
                d = g[i - 1, j] + 1
                g[i, j] = d if d < cap else cap
    for i in range(h - 2, -1, -1):
        for j in range(w):
            d = g[i + 1, j] + 1
            if d < g[i, j]:
                g[i, j] = d
    # along each row: the lower envelope of the parabolas (q − p)² + g[i, p]², with the
    # intersections as exact fractions zn / zd (zd > 0)
    f = np.empty(w, np.int64)
    v = np.empty(w, np.int64)
    zn = np.empty(w + 1, np.int64)
    zd = np.empty(w + 1, np.int64)
    for i in range(h):
        for j in range(w):
            f[j] = g[i, j] * g[i, j]
        k = 0
        v[0] = 0
        for q in range(1, w):
            while True:
                p = v[k]
                num = (f[q] + q * q) - (f[p] + p * p)
                den = 2 * (q - p)
                if k > 0 and num * zd[k] <= zn[k] * den:
                    k -= 1
                else:
                    break
            k += 1
            v[k] = q
            zn[k] = num
            zd[k] = den
        last = k
        k = 0
        for q in range(w):
            while k < last and zn[k + 1] < q * zd[k + 1]:
                k += 1
            p = v[k]
            d = (q - p) * (q - p) + f[p]
            fine[r0 + i, c0 + q] = table[d if d < kmax else kmax]


@numba.njit(cache=True, nogil=True)
def gather(values, base, offsets):  # pragma: no cover - compiled; tested through the matcher
    """``out[b, c, n] = values[base[b, n] + offsets[b, c]]`` (float32 (B, C, N)): the
    correlative search's lookups, as ``np.take(values, base[:, None, :] + offsets[:, :, None])``
    without its (B, C, N) index array; the caller keeps every index inside ``values``."""
    rows, n_pts = base.shape
    n_off = offsets.shape[1]
    out = np.empty((rows, n_off, n_pts), np.float32)
    for b in range(rows):
        for c in range(n_off):
            o = offsets[b, c]
            for n in range(n_pts):
                out[b, c, n] = values[base[b, n] + o]
    return out
