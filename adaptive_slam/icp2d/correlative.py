"""Correlative scan matching on a multi-resolution grid (Olson 2009; Cartographer's and Karto's
global initial alignment), for motions too large for a local ICP.

The target is rasterised into a likelihood field L (exp(−d²/2σ²) of the distance d to the nearest
target point) at a fine resolution. A coarse level stores, for each cell, the maximum of L over the
block of fine offsets it stands for, so a coarse score is an upper bound of every fine score below
it
(the branch-and-bound argument). All rotations of the window are scored exhaustively on the coarse
level in one vectorised gather; coarse candidates are then refined in descending order of their
bound
until the bound falls below the best fine score, which makes the result the exact maximum of the
fine
search. Written here because no maintained Python library offers a 2D correlative matcher.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import ndimage

from adaptive_slam.config_build import POSITIVE, at_least, domains, in_range
from adaptive_slam.errors import RegistrationError
from adaptive_slam.geometry.se2 import pose

FloatArray = NDArray[np.float64]


@domains(
    window_xy_m=POSITIVE,
    window_theta_rad=in_range(0.0, math.pi),
    angular_step_rad=POSITIVE,
    resolution_m=POSITIVE,
    coarse_factor=at_least(1),
    sigma_m=POSITIVE,
    max_points=at_least(3),
    max_range_m=POSITIVE,
    prior_sigma_xy_m=POSITIVE,
    prior_sigma_theta_rad=POSITIVE,
)
@dataclass(frozen=True)
class CorrelativeOptions:
    """Search window and grid: ``window_xy_m`` (± metres around the initial guess),
    ``window_theta_rad`` (± radians), ``angular_step_rad``, ``resolution_m`` (fine grid),
    ``coarse_factor`` (fine cells per coarse cell along each axis), ``sigma_m`` (likelihood-field
    width), ``max_points`` (source points are subsampled evenly to at most this many) and
    ``max_range_m`` (callers crop source and target to this distance from the sensor, so that
    long-range outdoor scans do not make the grid huge). ``prior_sigma_*``: the score is multiplied
    by exp(−½(|Δt|²/σ_xy² + Δθ²/σ_θ²)) of the offset from the initial guess, so that among equally
    good alignments (a corridor, a symmetric room) the one nearest the prediction wins, as in
    Cartographer's real-time correlative matcher; ``None`` switches a term off."""

    window_xy_m: float = 1.5
    window_theta_rad: float = float(np.deg2rad(60.0))
    angular_step_rad: float = float(np.deg2rad(1.0))
    resolution_m: float = 0.05
    coarse_factor: int = 8
    sigma_m: float = 0.08
    max_points: int = 150
    max_range_m: float = 20.0
    prior_sigma_xy_m: float | None = 1.0
    prior_sigma_theta_rad: float | None = 0.5

    def __post_init__(self) -> None:
        for name in ("window_xy_m", "angular_step_rad", "resolution_m", "sigma_m"):
            if getattr(self, name) <= 0:
                raise RegistrationError(f"{name} must be > 0, got {getattr(self, name)}")
        if self.coarse_factor < 1 or self.max_points < 3:
            raise RegistrationError("coarse_factor must be >= 1 and max_points >= 3")


@dataclass(frozen=True)
class CorrelativeResult:
    """Best pose [x, y, θ] of the source in the target frame, its score (mean likelihood of the
    source points, in [0, 1]), the number of fine candidates evaluated and the wall time."""

    transform: FloatArray
    score: float
    n_evaluated: int
    time_ms: float


_FIELD_TABLES: dict[tuple[float, float, int], NDArray[np.float32]] = {}


def _field_table(res: float, sigma: float, reach: int) -> NDArray[np.float32] | None:
    """The field exp(−d²/2σ²) in float32 at every squared cell distance k = 0 … reach², where
    d = √k·res is what ``distance_transform_edt`` returns (the square root of the exact integer
    sum of squares, times the cell size) — by the same float64 operations as on the distance
    array, so entry k is bit for bit the value of a cell at squared distance k. ``None`` if its
    last entry is not 0 (then farther cells would not all be 0 either)."""
    key = (res, sigma, reach)
    if key not in _FIELD_TABLES:
        dist = np.sqrt(np.arange(reach * reach + 1, dtype=np.float64)) * res
        _FIELD_TABLES[key] = np.exp(-0.5 * (dist / sigma) ** 2).astype(np.float32)
    table = _FIELD_TABLES[key]
    return table if table[-1] == 0 else None


def _reference_band(occ: NDArray[np.bool_], res: float, sigma: float) -> NDArray[np.float32]:
    """The field of a band by scipy's distance transform: what :mod:`._grid_kernels` computes
    (the fallback where no table applies)."""
    dist = ndimage.distance_transform_edt(occ) * res
    return np.asarray(np.exp(-0.5 * (dist / sigma) ** 2).astype(np.float32))


def _block_max(values: NDArray[np.float32], size: int, axis: int) -> NDArray[np.float32]:
    """``out[i] = max(values[i : i + size])`` along ``axis`` (the window cut at the end) of a
    non-negative field: scipy's ``maximum_filter1d(values, size, axis, origin=-(size // 2),
    mode="constant")``, exactly (a maximum has no rounding), by doubling windows — the maxima
    over 1, 2, 4, … cells, then two overlapping ones for a size that is no power of two — in
    log2(size) + 1 vectorised passes instead of a filter over every offset."""
    a = np.moveaxis(values, axis, 0)
    width = 1
    while 2 * width <= size:
        nxt = a.copy()
        np.maximum(a[:-width], a[width:], out=nxt[:-width])
        a, width = nxt, 2 * width
    if width < size:  # [i, i + size) = [i, i + width) ∪ [i + size − width, i + size)
        shift = size - width
        nxt = a.copy()
        np.maximum(a[:-shift], a[shift:], out=nxt[:-shift])
        a = nxt
    return np.asarray(np.moveaxis(a, 0, axis))


class LikelihoodGrid:
    """Fine and coarse likelihood fields of a target cloud (N, 2).

    The grid covers the target's bounding box grown by ``margin_m`` on every side; cells outside the
    target's reach hold 0. Lookups use flat indices, so the caller keeps queries inside the grid.
    """

    def __init__(
        self,
        target: ArrayLike,
        options: CorrelativeOptions,
        margin_m: float,
        extra_extent: FloatArray | None = None,
    ) -> None:
        pts = np.asarray(target, dtype=float).reshape(-1, 2)
        pts = pts[np.all(np.isfinite(pts), axis=1)]
        if len(pts) == 0:
            raise RegistrationError("correlative matching needs a non-empty target")
        res = options.resolution_m
        self.resolution = res
        self.factor = options.coarse_factor
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        if extra_extent is not None:
            lo, hi = np.minimum(lo, extra_extent[0]), np.maximum(hi, extra_extent[1])
        # two windows plus a coarse block: a source point outside the band where the whole window
        # fits in the grid is then farther than one window from every target point
        pad = 2.0 * margin_m + (options.coarse_factor + 2) * res
        self.origin = lo - pad
        size = np.ceil((hi + pad - self.origin) / res).astype(int) + 1
        cells = np.floor((pts - self.origin) / res).astype(int)
        # The field is exp(−d²/2σ²) in float32, which is exactly 0 beyond d = σ·√(300 ln 2) ≈
        # 14.4σ (below half the smallest float32 subnormal, 2⁻¹⁵⁰). So the distance transform
        # runs only on the band of the target's cells grown by that reach (distances inside it
        # equal the full grid's: every target cell lies inside), and the padding stays 0 — the
        # same grid as a transform over the whole padding, in about 60 % of the time.
        reach = int(np.ceil(options.sigma_m * np.sqrt(300.0 * np.log(2.0)) / res)) + 2
        b_lo = np.maximum(cells.min(axis=0) - reach, 0)
        b_hi = np.minimum(cells.max(axis=0) + reach + 1, size)
        occ = np.ones(tuple(b_hi - b_lo), dtype=bool)
        occ[cells[:, 0] - b_lo[0], cells[:, 1] - b_lo[1]] = False
        self.fine = np.zeros(tuple(size), dtype=np.float32)
        # the field by the compiled kernel and the block maximum by doubling windows: the same
        # grids, bit for bit, as scipy's distance transform and maximum filter (the fallback and
        # tests/test_icp2d.py), in about a quarter of the time
        from adaptive_slam.icp2d import _grid_kernels

        table = _field_table(res, options.sigma_m, reach)
        if table is not None:
            cap = int(np.sqrt(len(table) - 1)) + 1
            _grid_kernels.field_band(occ, table, cap, self.fine, int(b_lo[0]), int(b_lo[1]))
        else:
            self.fine[b_lo[0] : b_hi[0], b_lo[1] : b_hi[1]] = _reference_band(
                occ, res, options.sigma_m
            )
        # coarse[c] = max of fine over the block c + [0, f)²: a bound for every offset in the block
        # (0 wherever the block holds only zeros, so again computed on the band grown by f).
        f = self.factor
        c_lo, c_hi = np.maximum(b_lo - f, 0), np.minimum(b_hi + f, size)
        self.coarse = np.zeros_like(self.fine)
        self.coarse[c_lo[0] : c_hi[0], c_lo[1] : c_hi[1]] = _block_max(
            _block_max(self.fine[c_lo[0] : c_hi[0], c_lo[1] : c_hi[1]], f, 0), f, 1
        )
        self.shape = np.array(self.fine.shape)
        self.fine_flat = self.fine.ravel()
        self.coarse_flat = self.coarse.ravel()

    def cells(self, points: FloatArray) -> NDArray[np.intp]:
        """Integer cell coordinates (..., 2) of points (..., 2), clipped into the grid."""
        cells = np.floor((points - self.origin) / self.resolution).astype(np.intp)
        return np.clip(cells, 0, self.shape - 1)

    def flat(self, cells: NDArray[np.intp]) -> NDArray[np.intp]:
        """Flat (row-major) indices of integer cells (..., 2)."""
        return np.asarray(cells[..., 0] * self.shape[1] + cells[..., 1])

    def score(self, points: FloatArray) -> float:
        """Mean fine likelihood of points (N, 2) already in the target frame."""
        return float(self.fine_flat[self.flat(self.cells(points))].mean())


_BATCH = 32


def _prior(delta: NDArray[np.floating], sigma: float | None) -> FloatArray:
    if sigma is None:
        return np.ones_like(delta, dtype=float)
    return np.asarray(np.exp(-0.5 * (delta / sigma) ** 2))


def _descending_head(values: FloatArray, k: int) -> NDArray[np.intp]:
    """Indices of the ``k`` largest ``values`` in descending order (ties by index): the
    branch-and-bound below rarely goes past its first few batches, and a full sort of the
    (rotations × offsets) bounds cost more than the search itself."""
    if k >= len(values):
        return np.argsort(-values, kind="stable")
    head = np.argpartition(-values, k - 1)[:k]
    # stable order of the head: by value descending, ties by index, as the full sort
    head.sort()
    return head[np.argsort(-values[head], kind="stable")]


def correlative_match(
    source: ArrayLike,
    target: ArrayLike | LikelihoodGrid,
    initial: ArrayLike | None = None,
    options: CorrelativeOptions | None = None,
    min_score: float | None = None,
    exclude: ArrayLike | None = None,
    exclude_xy_m: float = 0.5,
    exclude_theta_rad: float = 0.1,
) -> CorrelativeResult:
    """Search the window around ``initial`` for the pose that best lays ``source`` (N, 2) onto
    ``target`` (M, 2, or a prebuilt :class:`LikelihoodGrid` that covers the window); returns a
    :class:`CorrelativeResult` whose score is the mean fine likelihood of the source points.
    With ``min_score``, the search stops as soon as no candidate can reach it (then the result is
    the initial guess with score 0). ``exclude`` (K, 3): poses whose neighbourhood — within
    ``exclude_xy_m`` in translation and ``exclude_theta_rad`` in rotation — is left out, so that
    calling again with the results found so far returns the next-best distinct peak (a corridor
    that fits a metre behind as well as a metre ahead); the initial guess with score 0 when nothing
    is left.
    """
    start = time.perf_counter()
    opts = options or CorrelativeOptions()
    src = np.asarray(source, dtype=float).reshape(-1, 2)
    src = src[np.all(np.isfinite(src), axis=1)]
    if len(src) < 3:
        raise RegistrationError(f"correlative matching needs >= 3 source points, got {len(src)}")
    if len(src) > opts.max_points:
        src = src[np.linspace(0, len(src) - 1, opts.max_points).astype(int)]
    x0 = np.zeros(3) if initial is None else np.asarray(initial, dtype=float).reshape(3)
    if isinstance(target, LikelihoodGrid):
        grid = target
    else:
        reach = float(np.linalg.norm(src, axis=1).max())
        extent = np.array([x0[:2] - reach, x0[:2] + reach])
        grid = LikelihoodGrid(target, opts, margin_m=opts.window_xy_m, extra_extent=extent)
    res, f = grid.resolution, grid.factor
    n_rot = int(np.floor(opts.window_theta_rad / opts.angular_step_rad))
    thetas = x0[2] + opts.angular_step_rad * np.arange(-n_rot, n_rot + 1)
    n_lin = int(np.ceil(opts.window_xy_m / res))
    coarse_offsets = np.arange(-n_lin, n_lin + 1, f)
    # rotated source points (R, N, 2) at the initial translation, as cells of the grid
    c, s = np.cos(thetas)[:, None], np.sin(thetas)[:, None]
    rx = c * src[None, :, 0] - s * src[None, :, 1] + x0[0]
    ry = s * src[None, :, 0] + c * src[None, :, 1] + x0[1]
    base_cells = np.floor((np.stack([rx, ry], axis=-1) - grid.origin) / grid.resolution)
    # keep base + offset inside the grid: clip the base so the whole window stays in range
    lo_c, hi_c = n_lin, grid.shape - n_lin - f
    # a point whose cell leaves no room for the whole window inside the grid scores 0: the grid's
    # padding makes it farther than one window from every target point. (Clipping it into the
    # grid instead would let the window's offsets carry it onto target points it cannot reach.)
    inside = np.all((base_cells >= lo_c) & (base_cells <= hi_c), axis=-1).astype(np.float32)
    clipped = np.clip(base_cells, lo_c, np.maximum(hi_c, lo_c)).astype(np.intp)
    base = grid.flat(clipped)  # (R, N)
    n_src = src.shape[0]
    ox, oy = np.meshgrid(coarse_offsets, coarse_offsets, indexing="ij")
    offs = np.stack([ox.ravel(), oy.ravel()], axis=-1)  # (T, 2)
    offs_flat = offs[:, 0] * grid.shape[1] + offs[:, 1]
    # the lookups coarse[base + offset] (R, T, N) by the compiled gather: the values of
    # np.take(grid.coarse_flat, base[:, None, :] + offs_flat[None, :, None]) without building
    # that million-entry index array (half the search's time)
    from adaptive_slam.icp2d._grid_kernels import gather

    offs_rows = np.broadcast_to(offs_flat, (len(base), len(offs_flat)))
    coarse_scores = (gather(grid.coarse_flat, base, offs_rows) @ inside[:, :, None])[..., 0] / n_src
    # prior weights; on the coarse level the weight at the block's point nearest the initial guess,
    # so the coarse score stays an upper bound of the weighted fine scores below it
    rot_w = _prior(opts.angular_step_rad * np.arange(-n_rot, n_rot + 1), opts.prior_sigma_theta_rad)
    nearest = np.clip(0, offs, offs + f - 1) * res
    coarse_scores *= (
        rot_w[:, None]
        * _prior(np.hypot(nearest[:, 0], nearest[:, 1]), opts.prior_sigma_xy_m)[None, :]
    )
    flat_scores = coarse_scores.ravel()
    order = _descending_head(flat_scores, 4 * _BATCH)
    block = np.stack(np.meshgrid(np.arange(f), np.arange(f), indexing="ij"), -1).reshape(-1, 2)
    block_flat = block[:, 0] * grid.shape[1] + block[:, 1]
    best_score, best = -1.0, (0, 0, 0)
    n_eval = 0
    floor = -1.0 if min_score is None else float(min_score)
    # excluded neighbourhoods as (rotation index range, x and y offset ranges in cells)
    excluded = []
    for e in np.asarray(np.zeros((0, 3)) if exclude is None else exclude, float).reshape(-1, 3):
        dth = (e[2] - x0[2] + np.pi) % (2 * np.pi) - np.pi
        excluded.append((dth, (e[0] - x0[0]) / res, (e[1] - x0[1]) / res))
    r_cells, r_rot = exclude_xy_m / res, exclude_theta_rad
    # refine coarse candidates in batches of descending bound, until the next bound cannot beat
    # the best fine score (or the caller's minimum score)
    first, head_only = 0, len(order) < len(flat_scores)
    while True:
        if first >= len(order):
            if not head_only:
                break
            # the sorted head is used up and the search goes on: the candidates left are those
            # not yet refined whose bound can still beat the best, in descending order
            rest = np.flatnonzero(flat_scores > max(best_score, floor))
            rest = rest[~np.isin(rest, order)]
            order = rest[np.argsort(-flat_scores[rest], kind="stable")]
            first, head_only = 0, False
            if len(order) == 0:
                break
        batch = order[first : first + _BATCH]
        first += _BATCH
        batch = batch[flat_scores[batch] > max(best_score, floor)]
        if len(batch) == 0:
            break
        ri, ti = np.unravel_index(batch, coarse_scores.shape)
        cand = offs_flat[ti][:, None] + block_flat[None, :]  # (B, f²)
        looked_up = gather(grid.fine_flat, base[ri], cand)  # (B, f², N)
        vals = (looked_up @ inside[ri][:, :, None])[..., 0] / n_src  # (B, f²)
        cand_xy = (offs[ti][:, None, :] + block[None, :, :]) * res
        vals = vals * rot_w[ri][:, None]
        vals = vals * _prior(np.hypot(cand_xy[..., 0], cand_xy[..., 1]), opts.prior_sigma_xy_m)
        if excluded:
            cand_cells = offs[ti][:, None, :] + block[None, :, :]  # (B, f², 2)
            rot = (thetas[ri] - x0[2])[:, None]
            for dth, ex, ey in excluded:
                near = (np.abs(rot - dth) < r_rot) & (
                    np.hypot(cand_cells[..., 0] - ex, cand_cells[..., 1] - ey) < r_cells
                )
                vals = np.where(near, -1.0, vals)
        n_eval += vals.size
        b, j = np.unravel_index(int(np.argmax(vals)), vals.shape)
        if vals[b, j] > best_score:
            best_score = float(vals[b, j])
            dx = int(offs[ti[b], 0] + block[j, 0])
            best = (int(ri[b]), dx, int(offs[ti[b], 1] + block[j, 1]))
    if best_score < 0:
        return CorrelativeResult(x0.copy(), 0.0, n_eval, 1e3 * (time.perf_counter() - start))
    ri, dx, dy = best
    result_pose = pose(x0[0] + dx * res, x0[1] + dy * res, thetas[ri])
    # report the plain mean likelihood (without the prior weight) of the chosen pose
    likelihood = float(grid.fine_flat[base[ri] + dx * grid.shape[1] + dy] @ inside[ri]) / n_src
    return CorrelativeResult(result_pose, likelihood, n_eval, 1e3 * (time.perf_counter() - start))


__all__ = ["CorrelativeOptions", "CorrelativeResult", "LikelihoodGrid", "correlative_match"]
