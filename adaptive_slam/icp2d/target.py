"""The fixed cloud of a 2D registration, prepared once: points, KD-tree and (lazily) normals.

A SLAM front-end aligns many scans against the same local map, so the KD-tree and the normals are
built once per map update and reused by every registration against it.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from typing import Any, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray
from pykdtree.kdtree import KDTree as _PyKDTree

from adaptive_slam.errors import RegistrationError

FloatArray = NDArray[np.float64]


class NeighbourIndex(Protocol):
    """Anything answering batched k-nearest-neighbour queries like scipy's ``cKDTree.query``."""

    def query(self, x: Any, k: int = ...) -> tuple[Any, Any]: ...


_OPENMP: Any = None
_DEPTH = 0


@contextlib.contextmanager
def single_thread() -> Iterator[None]:
    """Pin OpenMP to one thread inside the block (pykdtree's parallel queries cost more than they
    save for a few hundred points); re-entrant, so a registration holds it once for all of its
    queries. The previous limit is restored on exit."""
    global _OPENMP, _DEPTH
    if _DEPTH > 0:
        _DEPTH += 1
        try:
            yield
        finally:
            _DEPTH -= 1
        return
    if _OPENMP is None:
        from threadpoolctl import ThreadpoolController

        _OPENMP = ThreadpoolController().select(user_api="openmp")
    limiter = _OPENMP.limit(limits=1)
    _DEPTH = 1
    try:
        yield
    finally:
        _DEPTH = 0
        limiter.restore_original_limits()


class KDTree2D:
    """Exact nearest-neighbour index of a 2D cloud (N, 2), on pykdtree.

    pykdtree answers a 360-point batch about three times faster than scipy's ``cKDTree`` (measured
    32 µs against 99 µs), which is most of an ICP iteration here; Open3D's ``KDTreeFlann`` answers
    one query per Python call. Results are identical to ``cKDTree`` (distances float64, indices
    intp).
    """

    def __init__(self, points: FloatArray) -> None:
        self.points = np.ascontiguousarray(points, dtype=np.float64)
        self._tree = _PyKDTree(self.points, leafsize=16)

    def query(
        self, x: ArrayLike, k: int = 1, distance_upper_bound: float | None = None
    ) -> tuple[FloatArray, NDArray[np.intp]]:
        """Distances and indices of the ``k`` nearest points of each query point (M, 2)."""
        q = np.ascontiguousarray(x, dtype=np.float64).reshape(-1, 2)
        if _DEPTH > 0:  # already pinned by the caller (a registration): skip the context
            dist, idx = self._tree.query(q, k=k, distance_upper_bound=distance_upper_bound)
        else:
            with single_thread():
                dist, idx = self._tree.query(q, k=k, distance_upper_bound=distance_upper_bound)
        return np.asarray(dist, dtype=np.float64), idx.astype(np.intp)

    def query_unchecked(self, x: FloatArray) -> tuple[FloatArray, NDArray[np.uint32]]:
        """Nearest point of each query point for the inner loop of a registration: ``x`` must
        be C-contiguous float64 (M, 2) and the caller must hold :func:`single_thread`; no copies
        (indices as pykdtree returns them)."""
        dist, idx = self._tree.query(x, k=1)
        return dist, idx


def _as_points(points: ArrayLike, name: str) -> FloatArray:
    pts = np.asarray(points, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise RegistrationError(f"{name} must have shape (N, 2), got {pts.shape}")
    return pts


def estimate_normals_2d(points: FloatArray, tree: NeighbourIndex, k: int = 5) -> FloatArray:
    """Unit normals (N, 2) of a planar cloud by a least-squares (PCA) line fit to k neighbours.

    The normal is the eigenvector of the smallest eigenvalue of each neighbourhood's 2×2 covariance,
    taken in closed form (the principal axis angle is ½·atan2(2·c_xy, c_xx − c_yy)), so the whole
    cloud is one vectorised pass. Written here because Open3D's normal estimation is 3D-only: on a
    z = 0 cloud it returns the z axis.
    """
    n = len(points)
    if n == 0:
        return np.zeros((0, 2))
    k_eff = int(min(max(k, 2), n))
    _, idx = tree.query(points, k=k_eff)
    idx = np.asarray(idx).reshape(n, k_eff)
    neigh = points[idx]  # (N, k, 2)
    centred = neigh - neigh.mean(axis=1, keepdims=True)
    cxx = np.einsum("nk,nk->n", centred[..., 0], centred[..., 0])
    cyy = np.einsum("nk,nk->n", centred[..., 1], centred[..., 1])
    cxy = np.einsum("nk,nk->n", centred[..., 0], centred[..., 1])
    axis_angle = 0.5 * np.arctan2(2.0 * cxy, cxx - cyy)
    return np.column_stack([-np.sin(axis_angle), np.cos(axis_angle)])


class TargetCloud:
    """A fixed point cloud (N, 2) in metres with its KD-tree and cached k-neighbour PCA normals."""

    def __init__(self, points: ArrayLike, normal_neighbours: int = 5) -> None:
        self.points = _as_points(points, "target")
        finite = np.all(np.isfinite(self.points), axis=1)
        if not np.all(finite):
            self.points = self.points[finite]
        self.tree = KDTree2D(self.points) if len(self.points) else None
        self.normal_neighbours = normal_neighbours
        self._normals: FloatArray | None = None

    def __len__(self) -> int:
        return len(self.points)

    @property
    def normals(self) -> FloatArray:
        """Unit normals (N, 2), computed on first use."""
        if self._normals is None:
            if self.tree is None:
                self._normals = np.zeros((0, 2))
            else:
                self._normals = estimate_normals_2d(self.points, self.tree, self.normal_neighbours)
        return self._normals

    def nearest(self, query: FloatArray) -> tuple[FloatArray, NDArray[np.intp]]:
        """Distances (M,) and indices (M,) of the nearest target point of each query point."""
        if self.tree is None:
            return np.full(len(query), np.inf), np.zeros(len(query), dtype=np.intp)
        dist, idx = self.tree.query(query, k=1)
        return np.asarray(dist, dtype=float), np.asarray(idx, dtype=np.intp)

    def nearest_unchecked(self, query: FloatArray) -> tuple[FloatArray, NDArray[Any]]:
        """``nearest`` for a registration's inner loop (see ``KDTree2D.query_unchecked``)."""
        if self.tree is None:
            return np.full(len(query), np.inf), np.zeros(len(query), dtype=np.intp)
        return self.tree.query_unchecked(query)


def as_target(target: ArrayLike | TargetCloud, normal_neighbours: int = 5) -> TargetCloud:
    """Return ``target`` as a :class:`TargetCloud` (no copy when it already is one)."""
    if isinstance(target, TargetCloud):
        return target
    return TargetCloud(target, normal_neighbours=normal_neighbours)
