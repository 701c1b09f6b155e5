"""Registration engines of the 3D front-end behind one interface.

Every engine aligns a downsampled scan (sensor frame) to a :class:`Submap` (world frame) from an
initial guess:

- ``gicp`` (the racing pipeline's default), ``plane_icp``, ``icp``: small_gicp's registrations;
- ``p2pl_p2p``: the paper's eq. 1 — one Gauss–Newton problem with a point-to-plane residual for
  every planar feature point and a point-to-point residual for every edge feature point,
  correspondences re-found by small_gicp's KD-tree each iteration. Its normal matrix H at the
  initial guess is exactly the one whose diagonal the constrainability score is, so the pipeline
  reads c and the eigenvalue baseline from it at no extra cost;
- ``kiss_icp``: kiss-icp's robust point-to-point registration against a ``VoxelHashMap``.

Why GICP is the default although the paper's residual is point-to-plane
(``python benchmarks/engines.py``, BENCHMARKS.md section 6): on the default IMS race every other
engine lost the walled start straight, where the car accelerates, within 17–39 scans (77–173 m)
under both static configurations, while GICP held the first 300 scans under both. The reported
residual ρ is point-to-plane whatever the engine.

The libraries expose neither the mixed residual of eq. 1 nor their normal matrix at the initial
guess (small_gicp reports H of its last iteration only; kiss-icp only the pose), which is why
``p2pl_p2p`` is written here: numpy over small_gicp's C++ nearest-neighbour search.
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
EngineName = Literal["p2pl_p2p", "plane_icp", "gicp", "icp", "kiss_icp"]
ENGINES: tuple[str, ...] = ("p2pl_p2p", "plane_icp", "gicp", "icp", "kiss_icp")


class Submap:
    """A crop of the prior map prepared for registration: small_gicp cloud with normals and
    covariances, its KD-tree, and numpy views of points and normals (world frame)."""

    def __init__(self, points: FloatArray, num_neighbors: int = 10, num_threads: int = 1) -> None:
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
    rotation step < ``rotation_eps`` rad and translation step < ``translation_eps`` m."""

    name = "p2pl_p2p"

    def __init__(
        self,
        num_threads: int = 1,
        damping: float = 1e-3,
        rotation_eps: float = 0.1 * np.pi / 180.0,
        translation_eps: float = 1e-3,
    ) -> None:
        self.num_threads = num_threads
        self.damping = damping
        self.rotation_eps = rotation_eps
        self.translation_eps = translation_eps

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
        for it in range(max(int(max_iterations), 1)):
            R, t = pose[:3, :3], pose[:3, 3]
            world = src @ R.T + t
            idx, _, plane, point = submap.pairs(world, max_correspondence_distance_m, edge)
            H, b = _plane_point_system(src, world, submap, idx, plane, point, R)
            if initial is None:
                initial = InitialLinearization(H.copy(), int(plane.sum()), int(point.sum()))
            iterations = it + 1
            if not (plane.any() or point.any()):
                break
            damped = H + self.damping * np.diag(np.diag(H)) + 1e-9 * np.eye(6)
            try:
                xi = -np.linalg.solve(damped, b)
            except np.linalg.LinAlgError:
                break
            pose = pose @ se3.exp_se3(xi)
            if (
                np.linalg.norm(xi[:3]) < self.rotation_eps
                and np.linalg.norm(xi[3:]) < self.translation_eps
            ):
                converged = True
                break
        elapsed = 1e3 * (time.perf_counter() - start)
        return AlignResult(pose, iterations, converged, elapsed, initial)


def _plane_point_system(
    src: FloatArray,
    world: FloatArray,
    submap: Submap,
    idx: NDArray[np.int64],
    plane: NDArray[np.bool_],
    point: NDArray[np.bool_],
    R: FloatArray,
) -> tuple[FloatArray, FloatArray]:
    """``H = Σ JᵀJ`` and ``b = Σ Jᵀr`` (sensor-frame Jacobians, see ``PlanePointGnEngine``)."""
    n = submap.normals[idx[plane]]
    n_s = n @ R  # Rᵀ n, row-wise
    p_pl, p_pp = src[plane], src[point]
    H = normal_matrix_unchecked(p_pl, n_s, p_pp)
    b = np.zeros(6)
    if len(p_pl):
        r = np.einsum("ij,ij->i", world[plane] - submap.points[idx[plane]], n)
        b[:3] += np.cross(p_pl, n_s).T @ r
        b[3:] += n_s.T @ r
    if len(p_pp):
        # Jᵀr of J = [−[p]×, I]: [Σ p × r_s, Σ r_s] with r_s = Rᵀ r
        r_s = (world[point] - submap.points[idx[point]]) @ R
        b[:3] += np.cross(p_pp, r_s).sum(axis=0)
        b[3:] += r_s.sum(axis=0)
    return H, b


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
    ``p2pl_p2p`` (the paper's eq. 1) or ``kiss_icp``."""
    if name == "p2pl_p2p":
        return PlanePointGnEngine(num_threads=num_threads)
    if name in ("plane_icp", "gicp", "icp"):
        engine: RegistrationEngine = SmallGicpEngine(name, num_threads)  # type: ignore[arg-type]
        return engine
    if name == "kiss_icp":
        return KissIcpEngine(num_threads=num_threads)
    raise ConfigError(f"registration engine {name!r}: use one of {', '.join(ENGINES)}")
