"""Registration engines of the 3D front-end behind one interface.

Every engine aligns a downsampled scan (sensor frame) to a :class:`Submap` (world frame) from an
initial guess:

- ``gicp`` (the racing pipeline's default), ``plane_icp``, ``icp``: small_gicp's registrations
  (small_gicp's ``PLANE_ICP`` is not a scalar point-to-plane residual: it minimises
  ``‖n ⊙ (q − T p)‖²``, element-wise);
- ``p2pl``: Gauss–Newton point-to-plane for every feature point whose map neighbourhood is a
  plane (``Submap.flatness`` ≤ 0.1), other pairs dropped — the best point-to-plane engine found;
- ``p2pl_p2p``: the paper's eq. 1 — one Gauss–Newton problem with a point-to-plane residual for
  every planar feature point and a point-to-point residual for every edge feature point,
  correspondences re-found by small_gicp's KD-tree each iteration. Its normal matrix H at the
  initial guess is exactly the one whose diagonal the constrainability score is, so the pipeline
  reads c and the eigenvalue baseline from it at no extra cost;
- ``kiss_icp``: kiss-icp's robust point-to-point registration against a ``VoxelHashMap``.

Why GICP is the default although the paper's residual is point-to-plane (BENCHMARKS.md sections
5 and 6). On the walled straights of the IMS race the along-track direction is constrained
almost only by the ground's undulation (Σ n_x² ≈ 0.005–0.02 over a scan). Eq. 1 loses it: most
"edge" points there are ground points labelled edges by the rough ground's curvature, and as
point-to-point pairs on the 0.4 m map grid each adds unit stiffness along the track, so the
estimate sticks to the (lagging) constant-velocity prediction; and the normals fitted on
wall–ground junctions and wall ends are arbitrary, with along-track components that outweigh the
true ground slope. Eq. 1, small_gicp's point-to-plane and point-to-point and kiss-icp lost the
start straight within 17–39 scans. ``p2pl`` removes both causes and holds it, but without
GICP's regularisation its along-track estimate follows the ground-slope noise at constant speed:
over 5 laps on 5 tracks the conservative configuration failed 17/25 laps with it, 8/25 with
GICP (with a 1e-4 in-plane regularisation, ``plane_regularization``, it still failed 5/5 laps on
Oschersleben, where GICP failed none). The reported residual ρ is point-to-plane whatever the
engine.

The libraries expose neither these residuals nor their normal matrix at the initial guess
(small_gicp reports H of its last iteration only; kiss-icp only the pose), which is why the
Gauss–Newton engines are written here: numpy over small_gicp's C++ nearest-neighbour search.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Literal, Protocol

import numpy as np
import small_gicp
from numpy.typing import NDArray

from adaptive_slam.errors import ConfigError
from adaptive_slam.geometry import se3
from adaptive_slam.lidar.constrainability import normal_matrix_unchecked

FloatArray = NDArray[np.float64]
EngineName = Literal["gicp", "p2pl", "p2pl_p2p", "plane_icp", "icp", "kiss_icp"]
ENGINES: tuple[str, ...] = ("gicp", "p2pl", "p2pl_p2p", "plane_icp", "icp", "kiss_icp")
#: The ``PlanePointGnEngine`` options of the ``p2pl`` engine: every matched feature point
#: point-to-plane where the map is planar there (σ₀/σ₁ ≤ 0.1, separating the ground from
#: wall–ground junctions and wall ends on the simulated tracks), the other pairs dropped.
P2PL_OPTIONS: dict[str, object] = {"edge_residual": "plane", "flatness_max": 0.1}


def neighbourhood_flatness(
    points: FloatArray, tree: small_gicp.KdTree, query: NDArray[np.int64], k: int, threads: int
) -> FloatArray:
    """``σ₀/σ₁`` (square roots of the smallest and middle eigenvalues of the covariance of the
    ``k`` nearest points of ``points``, the point included) of the points ``query``: near 0 where
    the neighbourhood is a plane and a fitted normal is meaningful, towards 1 on lines, corners and
    wall–ground junctions, where it is arbitrary. small_gicp keeps only regularised covariances, so
    this is computed here."""
    nb = np.asarray(tree.batch_knn_search(points[query], k, num_threads=threads)[0], np.int64)
    nb = np.where(nb < 0, query[:, None], nb)  # fewer points than neighbours: repeat
    neigh = points[nb]
    centred = neigh - neigh.mean(axis=1, keepdims=True)
    cov = np.einsum("nki,nkj->nij", centred, centred) / k
    sigma = np.sqrt(np.maximum(np.linalg.eigvalsh(cov), 0.0))  # ascending
    out: FloatArray = sigma[:, 0] / np.maximum(sigma[:, 1], 1e-12)
    return out


class FlatnessCache:
    """``neighbourhood_flatness`` of the points of a whole (prior) map, computed on first use per
    point over the map's own KD-tree and kept: a property of the map alone, so the same for every
    submap and every lap (a submap's crop would truncate neighbourhoods at its border)."""

    def __init__(self, points: FloatArray, k: int = 10) -> None:
        self.points = np.ascontiguousarray(points, dtype=np.float64)
        self.k = int(k)
        self._values = np.full(len(self.points), np.nan)
        # built on first use: engines that never ask for flatness (GICP) pay nothing
        self._tree: small_gicp.KdTree | None = None

    def __call__(self, idx: NDArray[np.int64]) -> FloatArray:
        """Flatness of the map points ``idx``."""
        todo = np.unique(idx[np.isnan(self._values[idx])])
        if len(todo):
            if self._tree is None:
                self._tree = small_gicp.KdTree(self.points, num_threads=1)
            self._values[todo] = neighbourhood_flatness(self.points, self._tree, todo, self.k, 1)
        out: FloatArray = self._values[idx]
        return out


class Submap:
    """A crop of the prior map prepared for registration: small_gicp cloud with normals and
    covariances, its KD-tree, and numpy views of points and normals (world frame)."""

    def __init__(
        self,
        points: FloatArray,
        num_neighbors: int = 10,
        num_threads: int = 1,
        flatness: tuple[FlatnessCache, NDArray[np.int64]] | None = None,
    ) -> None:
        """``flatness``: the prior map's :class:`FlatnessCache` and the map index of each of
        ``points`` (the crop); without it, flatness is computed over the submap itself."""
        self.points = np.ascontiguousarray(points, dtype=np.float64)
        self.cloud = small_gicp.PointCloud(self.points)
        self.tree = small_gicp.KdTree(self.cloud, num_threads=num_threads)
        small_gicp.estimate_normals_covariances(
            self.cloud, self.tree, num_neighbors=num_neighbors, num_threads=num_threads
        )
        self.normals = np.asarray(self.cloud.normals())[:, :3].copy()
        # small_gicp leaves a zero normal where the neighbourhood is degenerate
        self.normal_ok = np.abs(np.linalg.norm(self.normals, axis=1) - 1.0) < 1e-3
        self._kiss_map: object | None = None
        self.num_threads = num_threads
        self._flatness_source = flatness
        self._flatness: FlatnessCache | None = None

    def __len__(self) -> int:
        return len(self.points)

    def nearest(self, query: FloatArray) -> tuple[NDArray[np.int64], FloatArray]:
        """Index and distance of the nearest submap point for each query point (world frame)."""
        if len(query) == 0:
            return np.zeros(0, np.int64), np.zeros(0)
        idx, sq = self.tree.batch_nearest_neighbor_search(query, num_threads=self.num_threads)
        return np.asarray(idx, np.int64), np.sqrt(np.asarray(sq, np.float64))

    def pairs(
        self,
        world: FloatArray,
        max_distance_m: float,
        edge_mask: NDArray[np.bool_] | None = None,
    ) -> tuple[NDArray[np.int64], NDArray[np.bool_], NDArray[np.bool_], NDArray[np.bool_]]:
        """Correspondences of world-frame points: the nearest submap point's index (meaningful
        only where ``ok``), ``ok`` (one within ``max_distance_m``), and the split the paper's
        eq. 1 and score use — ``plane``: matched, not an edge point (``edge_mask``) and a valid
        map normal (point-to-plane); ``point``: the other matched ones (point-to-point)."""
        # batch_knn_search returns numpy arrays (batch_nearest_neighbor_search returns lists,
        # slower to convert); uint64 "none" becomes −1, a valid index masked out by ``ok``
        idx_raw, sq = self.tree.batch_knn_search(world, 1, num_threads=self.num_threads)
        idx = idx_raw[:, 0].astype(np.int64)
        ok = sq[:, 0] <= float(max_distance_m) ** 2
        plane = ok & self.normal_ok[idx]
        if edge_mask is not None:
            plane &= ~edge_mask
        return idx, ok, plane, ok & ~plane

    def flatness(self, idx: NDArray[np.int64], num_neighbors: int = 10) -> FloatArray:
        """:func:`neighbourhood_flatness` (k = ``num_neighbors``) of the submap points ``idx``,
        from the prior map's cache when the submap was given one (with the same k), else
        computed over the submap and cached per point."""
        idx = np.asarray(idx, np.int64)
        if self._flatness_source is not None and self._flatness_source[0].k == num_neighbors:
            cache, map_index = self._flatness_source
            return cache(map_index[idx])
        if self._flatness is None or self._flatness.k != num_neighbors:
            self._flatness = FlatnessCache(self.points, num_neighbors)
        return self._flatness(idx)

    def kiss_map(self, voxel_size_m: float) -> object:
        """The submap as a kiss-icp ``VoxelHashMap`` (built lazily, once per submap)."""
        if self._kiss_map is None:
            from kiss_icp.mapping import VoxelHashMap

            vmap = VoxelHashMap(voxel_size_m, max_distance=1e9, max_points_per_voxel=20)
            vmap.add_points(self.points)
            self._kiss_map = vmap
        return self._kiss_map


@dataclass
class InitialLinearization:
    """The normal matrix ``H = Σ JᵀJ`` (6, 6; rows [θx θy θz tx ty tz], sensor frame) of the
    correspondences formed at the initial guess, before any update, with their numbers: ``n_plane``
    point-to-plane and ``n_point`` point-to-point pairs. ``diag(H)`` is the paper's ``C^tot``."""

    hessian: FloatArray
    n_plane: int
    n_point: int


@dataclass
class AlignResult:
    """One registration: pose (4×4, sensor → world), iterations (−1 when the engine does not
    report them), whether it converged, the engine's wall time in milliseconds and, for engines
    that form it, the linearization at the initial guess."""

    pose: FloatArray
    iterations: int
    converged: bool
    time_ms: float
    initial: InitialLinearization | None = None


class RegistrationEngine(Protocol):
    """``align(source_sensor, submap, initial_guess, max_correspondence_distance_m,
    max_iterations, edge_mask=None) -> AlignResult``; ``edge_mask`` (N,) marks the source points
    that are edge features (engines with one residual type ignore it)."""

    name: str

    def align(
        self,
        source: FloatArray,
        submap: Submap,
        initial_guess: FloatArray,
        max_correspondence_distance_m: float,
        max_iterations: int,
        edge_mask: NDArray[np.bool_] | None = None,
    ) -> AlignResult: ...


class PlanePointGnEngine:
    """Gauss–Newton on the paper's eq. 1: ``Σ_planar (n_iᵀ(R p_i + t − q_i))² + Σ_edge
    ‖R p_i + t − q_i‖²`` with the right perturbation ``T ← T·Exp([ω; v])``, so each Jacobian is
    the paper's sensor-frame ``J^p2pl = [(p × n_s)ᵀ, n_sᵀ]`` (``n_s = Rᵀ n``) and
    ``J^p2p = [−[p]×, I]``.

    Each iteration: one small_gicp KD-tree query for all source points; pairs farther than the
    correspondence distance are dropped; a planar point whose map neighbour has no valid normal
    becomes a point-to-point pair. The step solves ``(H + λ·diag(H)) ξ = −b`` (λ = ``damping``, a
    light Levenberg–Marquardt term, as small_gicp's optimiser, that keeps a direction the scene
    does not constrain at the guess instead of letting noise move it); convergence as small_gicp:
    rotation step < ``rotation_eps`` rad and translation step < ``translation_eps`` m, or a
    2-cycle (two steps running that each undo the previous one to within 10 %: the pairs flip
    between two sets; the pose is then taken half-way).

    Options (the defaults are eq. 1 as above); they exist because on the walled IMS straight the
    along-track direction is constrained only by the ground's undulation (Σ n_x² ≈ 0.005–0.02
    over a scan) while eq. 1 loses it (``benchmarks/engines.py``):

    - ``edge_residual="plane"``: edge points get the point-to-plane residual too. Most "edge"
      points there are ground points (rough-ground curvature): as point-to-point pairs on the
      0.4 m map grid each adds unit stiffness in every direction (≈ 90–400 along the track, 10⁴
      times the ground's information), so the estimate sticks to the prediction;
    - ``flatness_max``: a point-to-plane pair is kept only where its map neighbourhood is a plane,
      ``Submap.flatness`` ≤ this (σ₀/σ₁ of its ``flatness_neighbors`` nearest map points; 0.1
      separates the ground from wall–ground junctions and wall ends there); the other plane
      pairs are dropped. The normals small_gicp fits on junctions have along-track components of
      0.05–0.2 that outweigh the true ground slope (≈ 0.01) and bias the along-track estimate;
    - ``plane_regularization`` ε: the plane residual's metric becomes ``n nᵀ + ε (I − n nᵀ)``
      (GICP's 1e-3 ratio between normal and in-plane weights for a planar pair): a weak
      point-to-point pull that keeps the barely observed along-track direction near the
      prediction instead of following the ground-slope noise;
    - ``point_weight``: weight of the point-to-point pairs;
    - ``degeneracy_ratio``: solution remapping (Zhang, Kaess & Singh, ICRA 2016, as LOAM and
      LIO-SAM do): at the first iteration, the translation directions whose eigenvalue of the
      translational information (the Schur complement of H with the rotation marginalised out) is
      below this fraction of the largest are declared degenerate, and every step is solved in the
      subspace without them, so the estimate keeps the prediction there instead of following
      noise (the along-track direction on the walled straight above carries 10⁻⁵–10⁻⁴ of the
      vertical information)."""

    name = "p2pl_p2p"

    def __init__(
        self,
        num_threads: int = 1,
        damping: float = 1e-3,
        rotation_eps: float = 0.1 * np.pi / 180.0,
        translation_eps: float = 1e-3,
        edge_residual: Literal["point", "plane"] = "point",
        flatness_max: float | None = None,
        flatness_neighbors: int = 10,
        plane_regularization: float = 0.0,
        point_weight: float = 1.0,
        degeneracy_ratio: float | None = None,
    ) -> None:
        if edge_residual not in ("point", "plane"):
            raise ConfigError(f"edge_residual={edge_residual!r}: use 'point' or 'plane'")
        if not 0.0 <= plane_regularization <= 1.0:
            raise ConfigError(f"plane_regularization={plane_regularization!r}: use one in [0, 1]")
        if point_weight < 0.0:
            raise ConfigError(f"point_weight={point_weight!r}: use one ≥ 0")
        if degeneracy_ratio is not None and not 0.0 < degeneracy_ratio < 1.0:
            raise ConfigError(f"degeneracy_ratio={degeneracy_ratio!r}: use one in (0, 1) or None")
        self.num_threads = num_threads
        self.damping = damping
        self.rotation_eps = rotation_eps
        self.translation_eps = translation_eps
        self.edge_residual = edge_residual
        self.flatness_max = flatness_max
        self.flatness_neighbors = int(flatness_neighbors)
        self.plane_regularization = float(plane_regularization)
        self.point_weight = float(point_weight)
        self.degeneracy_ratio = degeneracy_ratio
        # only eq. 1 itself forms the paper's split (planar → point-to-plane, edge →
        # point-to-point, all pairs, unit weights), whose H at the guess the score can reuse
        self.forms_score_hessian = (
            edge_residual == "point"
            and flatness_max is None
            and self.plane_regularization == 0.0
            and self.point_weight == 1.0
        )

    def align(
        self,
        source: FloatArray,
        submap: Submap,
        initial_guess: FloatArray,
        max_correspondence_distance_m: float,
        max_iterations: int,
        edge_mask: NDArray[np.bool_] | None = None,
    ) -> AlignResult:
        start = time.perf_counter()
        src = np.ascontiguousarray(source, dtype=np.float64)
        edge = np.zeros(len(src), bool) if edge_mask is None else np.asarray(edge_mask, bool)
        if edge.shape != (len(src),):
            raise ValueError(f"edge_mask has shape {edge.shape}, expected ({len(src)},)")
        pose = np.array(initial_guess, dtype=np.float64)
        initial: InitialLinearization | None = None
        converged, iterations = False, 0
        xi_prev: FloatArray | None = None
        reversals = False
        basis: FloatArray | None = None  # the non-degenerate subspace (degeneracy_ratio)
        for it in range(max(int(max_iterations), 1)):
            R, t = pose[:3, :3], pose[:3, 3]
            world = src @ R.T + t
            idx, _, plane, point = submap.pairs(
                world,
                max_correspondence_distance_m,
                None if self.edge_residual == "plane" else edge,
            )
            if self.flatness_max is not None and plane.any():
                # keep the plane pairs whose map neighbourhood is flat (``plane`` is a fresh mask)
                plane[plane] = (
                    submap.flatness(idx[plane], self.flatness_neighbors) <= self.flatness_max
                )
            H, b = _plane_point_system(
                src,
                world,
                submap,
                idx,
                plane,
                point,
                R,
                self.plane_regularization,
                self.point_weight,
            )
            if it == 0 and self.forms_score_hessian:
                initial = InitialLinearization(H.copy(), int(plane.sum()), int(point.sum()))
            iterations = it + 1
            if not (plane.any() or point.any()):
                break
            if it == 0 and self.degeneracy_ratio is not None:
                basis = _well_constrained_basis(H, self.degeneracy_ratio)
            damped = H + self.damping * np.diag(np.diag(H)) + 1e-9 * np.eye(6)
            try:
                if basis is None:
                    xi = -np.linalg.solve(damped, b)
                else:
                    xi = -basis @ np.linalg.solve(basis.T @ damped @ basis, basis.T @ b)
            except np.linalg.LinAlgError:
                break
            reversed_ = xi_prev is not None and bool(
                np.linalg.norm(xi + xi_prev) < 0.1 * np.linalg.norm(xi)
            )
            if reversed_ and reversals:
                # a 2-cycle: the step undoes the previous one, twice running (nearest-neighbour
                # pairs, or the flatness gate, flipping between two sets in a weakly
                # constrained direction); stop half-way between the two poses, as converged. A
                # single reversal is left alone: a damped oscillation still converges.
                pose = pose @ se3.exp_se3(0.5 * xi)
                converged = True
                break
            reversals = reversed_
            pose = pose @ se3.exp_se3(xi)
            if (
                np.linalg.norm(xi[:3]) < self.rotation_eps
                and np.linalg.norm(xi[3:]) < self.translation_eps
            ):
                converged = True
                break
            xi_prev = np.asarray(xi, dtype=np.float64)
        elapsed = 1e3 * (time.perf_counter() - start)
        return AlignResult(pose, iterations, converged, elapsed, initial)


def _well_constrained_basis(H: FloatArray, ratio: float) -> FloatArray | None:
    """An orthonormal basis (6, 3 + k) of the update directions to keep: all three rotations and
    the k translation directions whose eigenvalue of the translational Schur complement of ``H``
    is at least ``ratio`` times the largest; ``None`` when none is degenerate."""
    h_rr, h_rt, h_tt = H[:3, :3], H[:3, 3:], H[3:, 3:]
    try:
        schur = h_tt - h_rt.T @ np.linalg.solve(h_rr + 1e-9 * np.eye(3), h_rt)
    except np.linalg.LinAlgError:
        return None
    evals, evecs = np.linalg.eigh(0.5 * (schur + schur.T))
    strong = evals >= ratio * max(float(evals[-1]), 0.0)
    if strong.all() or not strong.any():
        return None
    basis = np.zeros((6, 3 + int(strong.sum())))
    basis[:3, :3] = np.eye(3)
    basis[3:, 3:] = evecs[:, strong]
    return basis


def _plane_point_system(
    src: FloatArray,
    world: FloatArray,
    submap: Submap,
    idx: NDArray[np.int64],
    plane: NDArray[np.bool_],
    point: NDArray[np.bool_],
    R: FloatArray,
    plane_regularization: float = 0.0,
    point_weight: float = 1.0,
) -> tuple[FloatArray, FloatArray]:
    """``H = Σ JᵀWJ`` and ``b = Σ JᵀWr`` (sensor-frame Jacobians, see ``PlanePointGnEngine``):
    W = 1 for the plane rows and ``point_weight``·I for the point pairs; a plane pair's metric
    ``n nᵀ`` becomes ``(1 − ε) n nᵀ + ε I`` with ε = ``plane_regularization``."""
    n = submap.normals[idx[plane]]
    n_s = n @ R  # Rᵀ n, row-wise
    p_pl, p_pp = src[plane], src[point]
    eps = plane_regularization
    no_points = np.zeros((0, 3))
    H = (1.0 - eps) * normal_matrix_unchecked(p_pl, n_s, no_points)
    if len(p_pp) and point_weight > 0.0:
        H += point_weight * normal_matrix_unchecked(no_points, no_points, p_pp)
    if eps > 0.0 and len(p_pl):
        H += eps * normal_matrix_unchecked(no_points, no_points, p_pl)
    b = np.zeros(6)
    if len(p_pl):
        diff = world[plane] - submap.points[idx[plane]]
        r = np.einsum("ij,ij->i", diff, n)
        b[:3] += (1.0 - eps) * (np.cross(p_pl, n_s).T @ r)
        b[3:] += (1.0 - eps) * (n_s.T @ r)
        if eps > 0.0:
            b += eps * _point_gradient(p_pl, diff @ R)
    if len(p_pp) and point_weight > 0.0:
        r_s = (world[point] - submap.points[idx[point]]) @ R  # Rᵀ r
        b += point_weight * _point_gradient(p_pp, r_s)
    return H, b


def _point_gradient(p: FloatArray, r_s: FloatArray) -> FloatArray:
    """Jᵀr summed over point-to-point pairs, J = [−[p]×, I]: [Σ p × r_s, Σ r_s] (r_s = Rᵀ r)."""
    return np.concatenate([np.cross(p, r_s).sum(axis=0), r_s.sum(axis=0)])


class SmallGicpEngine:
    """small_gicp's ``PLANE_ICP``, ``GICP`` or ``ICP`` against a prepared submap."""

    def __init__(
        self, kind: Literal["plane_icp", "gicp", "icp"] = "plane_icp", num_threads: int = 1
    ):
        self.name: str = kind
        self._type = {"plane_icp": "PLANE_ICP", "gicp": "GICP", "icp": "ICP"}[kind]
        self.num_threads = num_threads

    def align(
        self,
        source: FloatArray,
        submap: Submap,
        initial_guess: FloatArray,
        max_correspondence_distance_m: float,
        max_iterations: int,
        edge_mask: NDArray[np.bool_] | None = None,
    ) -> AlignResult:
        start = time.perf_counter()
        cloud = small_gicp.PointCloud(np.ascontiguousarray(source, dtype=np.float64))
        if self._type == "GICP":  # GICP needs source covariances; the others only target normals
            small_gicp.estimate_covariances(cloud, num_neighbors=10, num_threads=self.num_threads)
        res = small_gicp.align(
            submap.cloud,
            cloud,
            submap.tree,
            init_T_target_source=initial_guess,
            registration_type=self._type,
            max_correspondence_distance=max_correspondence_distance_m,
            num_threads=self.num_threads,
            max_iterations=int(max_iterations),
        )
        elapsed = 1e3 * (time.perf_counter() - start)
        return AlignResult(
            np.asarray(res.T_target_source), int(res.iterations), bool(res.converged), elapsed
        )


class KissIcpEngine:
    """kiss-icp's point-to-point registration (robust Geman–McClure kernel) against the submap
    stored in a ``VoxelHashMap``; the kernel width is a third of the correspondence distance, as
    kiss-icp derives both from its adaptive threshold σ (distance 3σ, kernel σ)."""

    name = "kiss_icp"

    def __init__(self, voxel_size_m: float = 1.0, convergence: float = 1e-4, num_threads: int = 1):
        from kiss_icp.registration import Registration

        self.voxel_size_m = voxel_size_m
        self._max_iter = -1
        self._convergence = convergence
        self._threads = num_threads
        self._reg: Registration | None = None
        self._registration_cls = Registration

    def align(
        self,
        source: FloatArray,
        submap: Submap,
        initial_guess: FloatArray,
        max_correspondence_distance_m: float,
        max_iterations: int,
        edge_mask: NDArray[np.bool_] | None = None,
    ) -> AlignResult:
        start = time.perf_counter()
        if self._reg is None or self._max_iter != int(max_iterations):
            self._reg = self._registration_cls(
                int(max_iterations), self._convergence, self._threads
            )
            self._max_iter = int(max_iterations)
        pose = self._reg.align_points_to_map(
            points=np.ascontiguousarray(source, dtype=np.float64),
            voxel_map=submap.kiss_map(self.voxel_size_m),
            initial_guess=initial_guess,
            max_correspondance_distance=max_correspondence_distance_m,
            kernel=max_correspondence_distance_m / 3.0,
        )
        elapsed = 1e3 * (time.perf_counter() - start)
        return AlignResult(np.asarray(pose), -1, True, elapsed)


def make_engine(name: str, num_threads: int = 1) -> RegistrationEngine:
    """Engine by name: ``gicp`` (the front-end's default), ``plane_icp``, ``icp`` (small_gicp),
    ``p2pl`` (flatness-gated point-to-plane), ``p2pl_p2p`` (the paper's eq. 1) or ``kiss_icp``."""
    if name == "p2pl":
        engine = PlanePointGnEngine(num_threads=num_threads, **P2PL_OPTIONS)  # type: ignore[arg-type]
        engine.name = "p2pl"
        return engine
    if name == "p2pl_p2p":
        return PlanePointGnEngine(num_threads=num_threads)
    if name in ("plane_icp", "gicp", "icp"):
        small: RegistrationEngine = SmallGicpEngine(name, num_threads)  # type: ignore[arg-type]
        return small
    if name == "kiss_icp":
        return KissIcpEngine(num_threads=num_threads)
    raise ConfigError(f"registration engine {name!r}: use one of {', '.join(ENGINES)}")
