"""Registration engines of the 3D front-end behind one interface.

Both engines align a downsampled scan (sensor frame) to a :class:`Submap` (world frame) from an
initial guess. ``small_gicp`` gives point-to-plane ICP (the racing pipeline's default, because the
paper's residual ρ^surf is point-to-plane) and GICP; ``kiss-icp`` gives its robust point-to-point
registration against a ``VoxelHashMap``. Neither library exposes everything the controller needs
(correspondence counts at our threshold, the point-to-plane residual), so those are computed here
from one nearest-neighbour query at the final pose.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Literal, Protocol

import numpy as np
import small_gicp
from numpy.typing import NDArray

from adaptive_slam.errors import ConfigError

FloatArray = NDArray[np.float64]
EngineName = Literal["plane_icp", "gicp", "icp", "kiss_icp"]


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

    def kiss_map(self, voxel_size_m: float) -> object:
        """The submap as a kiss-icp ``VoxelHashMap`` (built lazily, once per submap)."""
        if self._kiss_map is None:
            from kiss_icp.mapping import VoxelHashMap

            vmap = VoxelHashMap(voxel_size_m, max_distance=1e9, max_points_per_voxel=20)
            vmap.add_points(self.points)
            self._kiss_map = vmap
        return self._kiss_map


@dataclass
class AlignResult:
    """One registration: pose (4×4, sensor → world), iterations (−1 when the engine does not
    report them), whether it converged, and the engine's wall time in milliseconds."""

    pose: FloatArray
    iterations: int
    converged: bool
    time_ms: float


class RegistrationEngine(Protocol):
    """``align(source_sensor, submap, initial_guess, max_correspondence_distance_m,
    max_iterations) -> AlignResult``."""

    name: str

    def align(
        self,
        source: FloatArray,
        submap: Submap,
        initial_guess: FloatArray,
        max_correspondence_distance_m: float,
        max_iterations: int,
    ) -> AlignResult: ...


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
    """Engine by name: ``plane_icp`` (default), ``gicp``, ``icp`` (small_gicp) or ``kiss_icp``."""
    if name in ("plane_icp", "gicp", "icp"):
        engine: RegistrationEngine = SmallGicpEngine(name, num_threads)  # type: ignore[arg-type]
        return engine
    if name == "kiss_icp":
        return KissIcpEngine(num_threads=num_threads)
    raise ConfigError(f"registration engine {name!r}: use plane_icp, gicp, icp or kiss_icp")
