"""The constrainability score: a 6-DoF measure of scan degeneracy from ICP residual sensitivities.

Implements section II-A ("Environmental Constrainability Estimation") of the racing paper. For a
point-to-plane correspondence ``(p_i, n_i)`` the residual ``r = n_iᵀ(R(θ) p_i + t − q_i)`` has the
Jacobian ``J_i^p2pl = n_iᵀ[−[p_i]×, I3]`` at θ = 0, for a point-to-point correspondence
``r = R(θ) p_i + t − q_i`` it is ``J_i^p2p = [−[p_i]×, I3]``; the Gauss-Newton normal matrix is
``H = Σ JᵀJ`` (eq. 1). The paper keeps only the diagonal of ``H``::

    C^p2pl = Σ_i [(p_i × n_i) ⊙ (p_i × n_i); n_i ⊙ n_i]
    C^p2p  = Σ_i [(11ᵀ − I)(p_i ⊙ p_i); 1]
    C^tot  = C^p2pl + C^p2p
    c^θ = C^tot,θ / ‖C^tot,θ‖∞,  c^t = C^tot,t / ‖C^tot,t‖∞,  c = [c^θ; c^t] ∈ [0, 1]^6   (2), (3)

The pose vector is ordered as the paper's ξ = [θᵀ tᵀ]ᵀ: rotation about x, y, z, then translation
along x, y, z. Points ``p_i`` and normals ``n_i`` are expressed in the sensor frame (the frame the
perturbation ξ acts in), in metres; a low entry means the scene constrains that axis weakly.
"""

from __future__ import annotations

from typing import Any, NamedTuple, Protocol

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]


class NearestNeighbourIndex(Protocol):
    """Anything answering ``query(x (N, 3), k=1, distance_upper_bound=r) -> (d (N,), idx (N,))``
    like scipy's ``cKDTree`` or pykdtree's ``KDTree``; a missing neighbour has ``d = inf`` and
    ``idx = len(data)``."""

    def query(
        self, x: FloatArray, /, *, k: int = ..., distance_upper_bound: float = ...
    ) -> tuple[Any, Any]: ...


def _as_points(name: str, value: ArrayLike) -> FloatArray:
    """``value`` as a finite float64 (N, 3) array; ``ValueError`` naming ``name`` otherwise."""
    a = np.asarray(value, dtype=np.float64)
    if a.ndim == 1 and a.size == 0:  # an empty list: zero correspondences
        a = a.reshape(0, 3)
    if a.ndim != 2 or a.shape[1] != 3:
        raise ValueError(f"{name} must have shape (N, 3), got {a.shape}")
    if not np.isfinite(a).all():
        raise ValueError(f"{name} has non-finite entries")
    return a


def _check_inputs(
    plane_points: ArrayLike, plane_normals: ArrayLike, point_points: ArrayLike
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """The three correspondence arrays validated: (N, 3), (N, 3) and (M, 3), finite float64."""
    p_pl = _as_points("plane_points", plane_points)
    n_pl = _as_points("plane_normals", plane_normals)
    p_pp = _as_points("point_points", point_points)
    if len(n_pl) != len(p_pl):
        raise ValueError(
            f"plane_normals has {len(n_pl)} rows for {len(p_pl)} plane_points; they must match"
        )
    return p_pl, n_pl, p_pp


def constrainability_diagonal(
    plane_points: ArrayLike, plane_normals: ArrayLike, point_points: ArrayLike
) -> FloatArray:
    """The unnormalised diagonal ``C^tot = C^p2pl + C^p2p`` (6,), float64, ordered [θx θy θz tx ty
    tz]. ``plane_points`` (N, 3) m and ``plane_normals`` (N, 3) are the point-to-plane pairs,
    ``point_points`` (M, 3) m the point-to-point ones, all in the sensor frame; rotation entries are
    in m² (normals are used as given, unit length expected), translation entries are counts (for
    unit normals). Equals ``diag(normal_matrix(...))``; zero correspondences give zeros.
    """
    return diagonal_unchecked(*_check_inputs(plane_points, plane_normals, point_points))


def diagonal_unchecked(p_pl: FloatArray, n_pl: FloatArray, p_pp: FloatArray) -> FloatArray:
    """``constrainability_diagonal`` without input validation (float64 (N, 3), (N, 3), (M, 3)
    arrays), for the per-scan hot path, in as few numpy calls as the formula allows (each call
    costs microseconds on a few hundred pairs). ``(p × n)_x² = p_y²n_z² + p_z²n_y² −
    2 (p_y n_y)(p_z n_z)`` and cyclically, so ``Σ (p×n) ⊙ (p×n)`` follows from the 3×3 moments
    ``A = Σ (p⊙p)(n⊙n)ᵀ`` and ``U = Σ (p⊙n)(p⊙n)ᵀ``; C^p2p is linear, so summed first."""
    nn = n_pl * n_pl
    A = (p_pl * p_pl).T @ nn
    u = p_pl * n_pl
    U = u.T @ u
    sq_pp = np.einsum("ij,ij->j", p_pp, p_pp)  # Σ_i p_i ⊙ p_i
    out = np.empty(6)
    out[0] = A[1, 2] + A[2, 1] - 2.0 * U[1, 2]
    out[1] = A[0, 2] + A[2, 0] - 2.0 * U[0, 2]
    out[2] = A[0, 1] + A[1, 0] - 2.0 * U[0, 1]
    # C^p2p: (11ᵀ − I) Σ p⊙p and Σ 1
    out[:3] += sq_pp.sum() - sq_pp
    out[3:] = nn.sum(axis=0) + float(len(p_pp))
    return out


@numba.njit(cache=True, nogil=True)
def _score_from_nearest_kernel(  # pragma: no cover - compiled; tested through the wrapper
    points, is_edge, R, sq_dist, nearest, max_sq_dist, normals, normal_ok
):
    n = points.shape[0]
    plane = np.zeros(n, np.bool_)
    point = np.zeros(n, np.bool_)
    diag = np.zeros(6)
    for i in range(n):
        if sq_dist[i] > max_sq_dist:
            continue
        px, py, pz = points[i, 0], points[i, 1], points[i, 2]
        j = nearest[i]
        if normal_ok[j] and not is_edge[i]:
            # the map normal in the sensor frame, Rᵀ n, and p × n: C^p2pl
            mx, my, mz = normals[j, 0], normals[j, 1], normals[j, 2]
            nx = R[0, 0] * mx + R[1, 0] * my + R[2, 0] * mz
            ny = R[0, 1] * mx + R[1, 1] * my + R[2, 1] * mz
            nz = R[0, 2] * mx + R[1, 2] * my + R[2, 2] * mz
            cx, cy, cz = py * nz - pz * ny, pz * nx - px * nz, px * ny - py * nx
            diag[0] += cx * cx
            diag[1] += cy * cy
            diag[2] += cz * cz
            diag[3] += nx * nx
            diag[4] += ny * ny
            diag[5] += nz * nz
            plane[i] = True
        else:
            # C^p2p: (11ᵀ − I)(p ⊙ p) and 1
            xx, yy, zz = px * px, py * py, pz * pz
            diag[0] += yy + zz
            diag[1] += xx + zz
            diag[2] += xx + yy
            diag[3] += 1.0
            diag[4] += 1.0
            diag[5] += 1.0
            point[i] = True
    c = np.zeros(6)
    for lo in (0, 3):
        top = max(diag[lo], diag[lo + 1], diag[lo + 2])
        if top > 0.0:
            for k in range(lo, lo + 3):
                c[k] = diag[k] / top
    return c, diag, plane, point


def score_from_nearest_unchecked(
    points: FloatArray,
    is_edge: BoolArray,
    R: FloatArray,
    sq_dist: FloatArray,
    nearest: NDArray[Any],
    max_sq_dist: float,
    normals: FloatArray,
    normal_ok: BoolArray,
) -> tuple[FloatArray, FloatArray, BoolArray, BoolArray]:
    """The score of a scan from its nearest-neighbour query, in one compiled pass — the
    per-scan hot path (about 20 numpy calls on a few hundred pairs cost more than the
    registration they measure; numba, as no library forms these sums). ``points`` (N, 3) sensor
    frame, queried at the pose with rotation ``R`` (3, 3; sensor → map); ``sq_dist``/``nearest``
    (N,) the squared distance to and index of each point's nearest map point; a pair exists
    within ``max_sq_dist``; it is point-to-plane when the map point's ``normals`` row (map frame)
    is valid (``normal_ok``) and the scan point is not an edge (``is_edge``), else
    point-to-point — the paper's split. Returns ``(c, C^tot, plane, point)``: the score,
    the diagonal, and the two masks (for the full normal matrix, if wanted). Equal to
    :func:`constrainability_score` of the same pairs up to rounding (tested)."""
    # contiguous arguments: numba compiles one specialisation per memory layout
    c = np.ascontiguousarray
    out: tuple[FloatArray, FloatArray, BoolArray, BoolArray] = _score_from_nearest_kernel(
        c(points),
        c(is_edge),
        c(R),
        c(sq_dist),
        c(nearest),
        float(max_sq_dist),
        c(normals),
        c(normal_ok),
    )
    return out


def compile_score_kernel() -> None:
    """Compile (or load from numba's on-disk cache) the kernel of
    :func:`score_from_nearest_unchecked` now, so the first scan's score time is not the
    compilation's (about 1 s the first time, 0.1 s from the cache)."""
    z3, z1 = np.zeros((1, 3)), np.zeros(1)
    score_from_nearest_unchecked(
        z3,
        np.zeros(1, np.bool_),
        np.eye(3),
        z1,
        np.zeros(1, np.uint64),
        1.0,
        z3,
        np.zeros(1, np.bool_),
    )


def score_from_diagonal_unchecked(diagonal: FloatArray) -> FloatArray:
    """``score_from_diagonal`` without input validation (a finite, non-negative float64 (6,)),
    for the per-scan hot path."""
    out = np.zeros(6)
    # ‖C^θ‖∞, ‖C^t‖∞ (entries are ≥ 0)
    rot, trans = float(diagonal[:3].max()), float(diagonal[3:].max())
    if rot > 0.0:
        out[:3] = diagonal[:3] / rot
    if trans > 0.0:
        out[3:] = diagonal[3:] / trans
    return out


def score_from_diagonal(diagonal: ArrayLike) -> FloatArray:
    """The paper's normalisation (eqs. 2–3) of a diagonal ``C^tot`` (6,): each 3-block divided by
    its largest entry, giving ``[c^θ; c^t]`` in [0, 1]^6. A block that is all zero (no constraint
    at all on rotation, or on translation, e.g. no correspondences) maps to zeros instead of 0/0,
    so "nothing constrained" reads as fully degenerate."""
    C = np.asarray(diagonal, dtype=np.float64)
    if C.shape != (6,):
        raise ValueError(f"diagonal must have shape (6,), got {C.shape}")
    if not np.isfinite(C).all() or (C < 0).any():
        raise ValueError("diagonal must be finite and non-negative")
    return score_from_diagonal_unchecked(C)


def constrainability_score(
    plane_points: ArrayLike, plane_normals: ArrayLike, point_points: ArrayLike
) -> FloatArray:
    """The constrainability score ``c = [c^θ; c^t]`` (6,) in [0, 1], float64, exactly as eqs. 2–3
    of the paper: ``C^tot`` from ``constrainability_diagonal`` with each of its rotation and
    translation blocks divided by the block's ∞-norm, rotation about x, y, z first, then
    translation along x, y, z. Inputs as ``constrainability_diagonal`` (sensor frame, metres).
    Zero correspondences (N = M = 0) give zeros(6); an all-zero block gives zeros for that block.
    """
    return score_from_diagonal(constrainability_diagonal(plane_points, plane_normals, point_points))


def normal_matrix(
    plane_points: ArrayLike, plane_normals: ArrayLike, point_points: ArrayLike
) -> FloatArray:
    """The Gauss-Newton normal matrix ``H = Σ J_iᵀ J_i`` (6, 6) of eq. 1, float64, built from the
    stacked Jacobians ``J_i^p2pl = n_iᵀ[−[p_i]×, I3]`` (1×6) and ``J_i^p2p = [−[p_i]×, I3]`` (3×6)
    of the correspondences (inputs as ``constrainability_diagonal``), rows/columns ordered
    [θx θy θz tx ty tz]. The full matrix the paper avoids; used as the eigenvalue baseline and to
    check that its diagonal is the score's ``C^tot``."""
    return normal_matrix_unchecked(*_check_inputs(plane_points, plane_normals, point_points))


def normal_matrix_unchecked(p_pl: FloatArray, n_pl: FloatArray, p_pp: FloatArray) -> FloatArray:
    """``normal_matrix`` without input validation (float64 (N, 3), (N, 3), (M, 3) arrays), for
    the per-scan hot path. Closed form, no (M, 3, 6) Jacobian stack: the point-to-plane rows are
    ``[(p × n)ᵀ, nᵀ]`` (n_iᵀ(−[p_i]×) = (p_i × n_i)ᵀ); the point-to-point blocks sum to
    ``[[Σ(|p|²I − ppᵀ), Σ[p]×], [−Σ[p]×, M·I]]``."""
    H = np.zeros((6, 6))
    if len(p_pl):
        j_pl = np.concatenate([np.cross(p_pl, n_pl), n_pl], axis=1)  # (N, 6)
        H += j_pl.T @ j_pl
    if len(p_pp):
        sp = p_pp.sum(axis=0)
        H[:3, :3] += np.eye(3) * float(np.einsum("ij,ij->", p_pp, p_pp)) - p_pp.T @ p_pp
        skew = np.array([[0.0, -sp[2], sp[1]], [sp[2], 0.0, -sp[0]], [-sp[1], sp[0], 0.0]])
        H[:3, 3:] += skew
        H[3:, :3] -= skew
        H[3:, 3:] += len(p_pp) * np.eye(3)
    return H


def hessian_eigenvalues(
    plane_points: ArrayLike, plane_normals: ArrayLike, point_points: ArrayLike
) -> FloatArray:
    """Eigenvalues (6,) of ``H = JᵀJ`` in ascending order, float64 (mixed units: m² for rotation,
    counts for translation, so their scale is not comparable across axes). The paper's baseline
    context ("raw eigenvalues of H"); a near-zero smallest eigenvalue marks a degenerate scene."""
    H = normal_matrix(plane_points, plane_normals, point_points)
    return np.asarray(np.linalg.eigvalsh(H), dtype=np.float64)


class ScoreInputs(NamedTuple):
    """Correspondences split for the score, sensor frame: ``plane_points`` (N, 3) m with their
    ``plane_normals`` (N, 3) unit, and ``point_points`` (M, 3) m. A tuple, so
    ``constrainability_score(*inputs)`` works; ``score()`` is the same."""

    plane_points: FloatArray
    plane_normals: FloatArray
    point_points: FloatArray

    @property
    def n_plane(self) -> int:
        """Number of point-to-plane correspondences N."""
        return len(self.plane_points)

    @property
    def n_point(self) -> int:
        """Number of point-to-point correspondences M."""
        return len(self.point_points)

    @property
    def n_matched(self) -> int:
        """Scan points that found a map neighbour within the distance bound (N + M)."""
        return self.n_plane + self.n_point

    def score(self) -> FloatArray:
        """``constrainability_score`` of these correspondences (6,)."""
        return constrainability_score(*self)


def correspondences_for_score(
    points_sensor: ArrayLike,
    map_points_world: ArrayLike,
    map_normals_world: ArrayLike | None,
    pose: ArrayLike,
    max_distance_m: float,
    kdtree: NearestNeighbourIndex | None = None,
    *,
    map_planar: ArrayLike | None = None,
    source_is_edge: ArrayLike | None = None,
    normal_tolerance: float = 1e-2,
) -> ScoreInputs:
    """Scan-to-map correspondences for the score, computed before ICP from the initial guess.

    ``points_sensor`` (N, 3) m, the (downsampled) scan in the sensor frame, is moved into the map
    frame by ``pose`` (4, 4, sensor → map, the initial guess); each point's nearest map point among
    ``map_points_world`` (K, 3) is looked up in ``kdtree`` (built on ``map_points_world`` — pass
    the pipeline's tree to avoid a rebuild; a ``cKDTree`` is built when ``None``; queries are
    float64) and pairs farther than ``max_distance_m`` are dropped, as are non-finite scan points.
    Split rule: a pair is point-to-plane when its map normal (``map_normals_world`` (K, 3)) is
    reliable — finite, ``| |n| − 1 | ≤ normal_tolerance``, and ``map_planar[k]`` where that (K,)
    bool flag array is given — otherwise point-to-point; ``map_normals_world=None`` makes every
    pair point-to-point. With ``source_is_edge`` (N,) bool (feature labels of the scan points),
    edge points always go to point-to-point and the other points follow the normal rule (a
    planar point without a usable normal cannot be point-to-plane, so it falls back). Returned
    points are the scan points in the SENSOR frame (the frame of the paper's p_i) and normals are
    rotated into it (``Rᵀ n``) and renormalised to unit length.
    """
    p_s = np.asarray(points_sensor, dtype=np.float64)
    if p_s.ndim == 1 and p_s.size == 0:
        p_s = p_s.reshape(0, 3)
    if p_s.ndim != 2 or p_s.shape[1] != 3:
        raise ValueError(f"points_sensor must have shape (N, 3), got {p_s.shape}")
    q_w = _as_points("map_points_world", map_points_world)
    n_map = len(q_w)
    n_w: FloatArray | None = None
    if map_normals_world is not None:
        n_w = np.asarray(map_normals_world, dtype=np.float64)
        if n_w.shape != (n_map, 3):
            raise ValueError(
                f"map_normals_world must have shape ({n_map}, 3) like map_points_world, "
                f"got {n_w.shape}"
            )
    planar: BoolArray | None = None
    if map_planar is not None:
        planar = np.asarray(map_planar, dtype=bool)
        if planar.shape != (n_map,):
            raise ValueError(f"map_planar must have shape ({n_map},), got {planar.shape}")
    is_edge: BoolArray | None = None
    if source_is_edge is not None:
        is_edge = np.asarray(source_is_edge, dtype=bool)
        if is_edge.shape != (len(p_s),):
            raise ValueError(f"source_is_edge must have shape ({len(p_s)},), got {is_edge.shape}")
    T = np.asarray(pose, dtype=np.float64)
    if T.shape != (4, 4) or not np.isfinite(T).all():
        raise ValueError(f"pose must be a finite (4, 4) matrix, got shape {T.shape}")
    if not (np.isfinite(max_distance_m) and max_distance_m > 0):
        raise ValueError(f"max_distance_m must be a positive finite number, got {max_distance_m}")
    if not normal_tolerance >= 0:
        raise ValueError(f"normal_tolerance must be non-negative, got {normal_tolerance}")

    empty = np.zeros((0, 3))
    finite = np.isfinite(p_s).all(axis=1)
    if n_map == 0 or not finite.any():
        return ScoreInputs(empty, empty.copy(), empty.copy())
    src_idx = np.flatnonzero(finite)
    rot, trans = T[:3, :3], T[:3, 3]
    p_w = np.ascontiguousarray(p_s[src_idx] @ rot.T + trans)

    if kdtree is None:
        kdtree = cKDTree(q_w)
    elif getattr(kdtree, "n", n_map) != n_map:  # cKDTree and pykdtree both expose .n
        raise ValueError(
            f"kdtree holds {getattr(kdtree, 'n', None)} points but map_points_world has {n_map}"
        )
    dist, idx = kdtree.query(p_w, k=1, distance_upper_bound=float(max_distance_m))
    dist = np.asarray(dist, dtype=np.float64).reshape(-1)
    idx = np.asarray(idx).reshape(-1).astype(np.intp)
    # a missing neighbour is (inf, K); the explicit bound also covers trees that ignore it
    matched = np.isfinite(dist) & (dist <= max_distance_m) & (idx >= 0) & (idx < n_map)
    src_idx, map_idx = src_idx[matched], idx[matched]

    use_plane = np.zeros(len(map_idx), dtype=bool)
    if n_w is not None:
        n_pair = n_w[map_idx]
        norm = np.linalg.norm(n_pair, axis=1)
        with np.errstate(invalid="ignore"):  # NaN normals compare False, which is the intent
            use_plane = np.isfinite(n_pair).all(axis=1) & (np.abs(norm - 1.0) <= normal_tolerance)
        if planar is not None:
            use_plane &= planar[map_idx]
        if is_edge is not None:
            use_plane &= ~is_edge[src_idx]
    plane_pts = p_s[src_idx[use_plane]]
    if n_w is not None and use_plane.any():
        n_sel = n_pair[use_plane]
        # rows: (Rᵀ n)ᵀ = nᵀ R; unit length so that each pair adds exactly 1 to Σ n⊙n
        plane_nrm = (n_sel @ rot) / norm[use_plane, None]
    else:
        plane_nrm = empty.copy()
    point_pts = p_s[src_idx[~use_plane]]
    return ScoreInputs(plane_pts, plane_nrm, point_pts)
