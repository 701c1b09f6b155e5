"""The LIO front-end's pieces: de-skewing a sweep with propagated motion, the registration cloud
of a sweep (voxelised LOAM-style features), and the local map of recent keyframes.

De-skew: each point is moved from the sensor frame at its own firing time into the sensor frame at
the sweep start, ``p' = T(t₀)⁻¹ T(t) p``, with the motion ``T(t)`` known at a few knots over the
sweep (IMU propagation, or a constant velocity without the IMU) and interpolated between them
(spherical for the rotation, linear for the translation).
"""

from __future__ import annotations

import numpy as np
import small_gicp
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation, Slerp

from adaptive_slam.datasets.pointcloud import PointCloudScan
from adaptive_slam.lidar.features import FeatureConfig
from adaptive_slam.lidar.registration import Submap

FloatArray = NDArray[np.float64]


#: Time bins of a sweep in :func:`deskew`: each point takes the motion at its bin's centre.
DESKEW_BINS = 2048


def deskew(
    points: FloatArray, times: FloatArray, knot_times: FloatArray, relative: FloatArray
) -> FloatArray:
    """Points (N, 3) fired at ``times`` (N,) s after the sweep start, expressed in the sensor frame
    at the sweep start; ``relative`` (M, 4, 4) is the sweep-start-from-sensor motion at the
    ascending ``knot_times`` (M,) (the first knot at 0, identity); times beyond the knots hold
    the nearest knot.

    The motion is interpolated (spherically for the rotation, linearly for the translation) at
    the centres of ``DESKEW_BINS`` equal time bins over the knots and each point takes its bin's:
    a time error of at most half a bin (24 µs of a 0.1 s sweep: 0.3 mm at 14 m/s), for one
    rotation per bin instead of one per point."""
    if len(points) == 0:
        return points.copy()
    t0, t1 = float(knot_times[0]), float(knot_times[-1])
    n_bins = DESKEW_BINS
    width = max(t1 - t0, 1e-12) / n_bins
    centres = t0 + (np.arange(n_bins) + 0.5) * width
    rot = Slerp(knot_times, Rotation.from_matrix(relative[:, :3, :3]))(centres).as_matrix()
    trans = np.column_stack([np.interp(centres, knot_times, relative[:, a, 3]) for a in range(3)])
    b = np.clip(((times - t0) / width).astype(np.int64), 0, n_bins - 1)
    out: FloatArray = np.einsum("nij,nj->ni", rot[b], points) + trans[b]
    return out


def voxel_downsample(points: FloatArray, voxel_m: float) -> FloatArray:
    """small_gicp's voxel-grid downsampling (one point per voxel: the mean), single-threaded
    because small_gicp's threaded version is not deterministic."""
    if len(points) == 0 or voxel_m <= 0:
        return np.asarray(points, float)
    cloud = small_gicp.voxelgrid_sampling(
        small_gicp.PointCloud(np.ascontiguousarray(points, dtype=np.float64)), voxel_m, 1
    )
    return np.asarray(cloud.points())[:, :3].copy()


def registration_cloud(
    scan: PointCloudScan,
    motion: tuple[FloatArray, FloatArray],
    features: FeatureConfig | None,
    voxel_m: float,
    max_columns: int | None = None,
) -> FloatArray:
    """The cloud a sweep is aligned with and the map is made of (sensor frame at the sweep
    start): its LOAM-style edge and planar features (``None``: every point), de-skewed with
    ``motion`` (knot times, relative poses; see :func:`deskew`) and voxelised at ``voxel_m``.

    ``max_columns``: a sweep that knows its columns and has more than that keeps every k-th
    column, k = ⌊columns / max_columns⌋, before anything else (features on the thinned rings:
    a k times coarser column step, which the 0.5 m voxels do not resolve within ~80 m at 1024
    columns and k = 2; it halves the feature and de-skew cost). Other sweeps keep every point.

    Features are taken on the sweep as delivered, before de-skewing, so that only the kept
    points are de-skewed: LOAM's smoothness sums ``X_j − X_i`` over a window symmetric about
    the point, in which the distortion (a shift growing linearly with the column, ≈ 1.4 mm a
    column at 14 m/s) cancels to first order."""
    stride = 1
    if max_columns is not None and scan.column is not None and len(scan):
        stride = max(int(scan.column.max() + 1) // int(max_columns), 1)
    if stride > 1 and scan.column is not None:
        keep_col = scan.column % stride == 0
        scan = scan.select(keep_col)
        assert scan.column is not None
        scan.column = (scan.column // stride).astype(np.int32)
    points, times = scan.points, scan.times
    if features is not None:
        fs = features.extract(scan)
        keep = np.union1d(fs.edge_idx, fs.planar_idx)
        points = points[keep]
        times = None if times is None else times[keep]
    if times is not None:
        points = deskew(points, times, *motion)
    return voxel_downsample(points, voxel_m)


class LocalMap:
    """The registration target: the registration clouds of the last ``n_keyframes`` keyframes
    (thinned to one every ``density_m`` along the path, see :meth:`select`) in the world frame
    (their current pose estimates), voxelised at ``voxel_m``, rebuilt when a keyframe is added
    or the estimates move (a loop)."""

    def __init__(
        self, n_keyframes: int, voxel_m: float, num_threads: int, density_m: float = 0.0
    ) -> None:
        self.n_keyframes = int(n_keyframes)
        self.voxel_m = float(voxel_m)
        self.num_threads = int(num_threads)
        self.density_m = float(density_m)
        self.submap: Submap | None = None
        self.used: list[int] = []  # the keyframes of the last rebuild

    def select(self, poses: FloatArray) -> list[int]:
        """The keyframes the map is made of: of the last ``n_keyframes``, walking back from the
        newest (always kept), each at least ``density_m`` from the last one kept (LIO-SAM's
        surroundingKeyframeDensity: the map spans more road for the same number of clouds)."""
        start = max(len(poses) - self.n_keyframes, 0)
        keep = [len(poses) - 1]
        for k in range(len(poses) - 2, start - 1, -1):
            if np.linalg.norm(poses[k][:3, 3] - poses[keep[-1]][:3, 3]) >= self.density_m:
                keep.append(k)
        return keep[::-1]

    def rebuild(self, clouds: list[FloatArray], poses: FloatArray) -> Submap:
        """Rebuild from the keyframe clouds (sensor frame) and their poses (K, 4, 4)."""
        self.used = self.select(poses)
        world = [clouds[k] @ poses[k][:3, :3].T + poses[k][:3, 3] for k in self.used]
        points = voxel_downsample(np.concatenate(world), self.voxel_m)
        self.submap = Submap(points, num_neighbors=10, num_threads=self.num_threads)
        return self.submap


def submap_of(
    clouds: list[FloatArray],
    poses: FloatArray,
    centre: int,
    half_width: int,
    voxel_m: float,
    num_threads: int,
) -> Submap:
    """A loop-verification target: the keyframes ``centre ± half_width`` in the world frame."""
    lo, hi = max(centre - half_width, 0), min(centre + half_width + 1, len(clouds))
    world = [clouds[k] @ poses[k][:3, :3].T + poses[k][:3, 3] for k in range(lo, hi)]
    return Submap(voxel_downsample(np.concatenate(world), voxel_m), 10, num_threads)
