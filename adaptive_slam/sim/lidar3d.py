"""A simulated 3D LiDAR: ray directions of a spinning or forward-looking sensor, cast into a scene.

``LidarModel`` describes the sensor (rings × columns, fields of view, range limits, Gaussian range
noise, per-ray dropout, sweep rate); ``cast_scan`` casts one sweep into an Open3D
``RaycastingScene`` (e.g. ``TrackWorld.scene``) with one ``cast_rays`` call and returns a
``PointCloudScan``. Columns fire one after the other over the sweep period, so with a moving
sensor (``pose_at`` a function of time) each column's rays leave from the pose at its firing time
and each point comes back in the sensor frame at its firing time, un-deskewed, as a real driver
delivers them (the motion distortion a LiDAR front-end has to undo with the per-point times).
Sensor frame: x forward, y left, z up; distances in metres, angles in degrees in the model and
radians in arrays.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from adaptive_slam.datasets.pointcloud import PointCloudScan
from adaptive_slam.errors import ConfigError

FloatArray = NDArray[np.float64]

#: A sensor pose source: one 4×4 pose (static sensor) or absolute times (K,) → poses (K, 4, 4).
PoseSource = ArrayLike | Callable[[FloatArray], ArrayLike]


@dataclass(frozen=True)
class LidarModel:
    """A multi-beam LiDAR: ``n_rings`` beams × ``n_columns`` firings per sweep.

    Rings are spread evenly over elevations ``v_fov_min_deg`` … ``v_fov_max_deg`` (ring 0 the
    lowest); columns evenly over ``h_fov_deg`` of azimuth, each column at the centre of its cell.
    A 360° sensor starts its sweep behind the vehicle and turns clockwise seen from above (left,
    forward, right, back, as Velodyne/Ouster sensors do), a narrower one sweeps its field, centred
    on +x, from left to right. A sweep lasts ``1 / rate_hz`` seconds and column j fires
    ``j / (n_columns · rate_hz)`` after its start. Returns nearer than ``min_range_m`` or farther
    than ``max_range_m`` (after noise) are dropped, as are misses; the range has Gaussian noise
    of standard deviation ``range_noise_m`` along the ray and each ray is lost with probability
    ``dropout``. The mounting is not part of the model: the pose given to ``cast_scan`` is the
    sensor's own.
    """

    n_rings: int = 64
    n_columns: int = 1024
    h_fov_deg: float = 360.0
    v_fov_min_deg: float = -24.8
    v_fov_max_deg: float = 2.0
    max_range_m: float = 120.0
    min_range_m: float = 1.0
    range_noise_m: float = 0.02
    dropout: float = 0.0
    rate_hz: float = 10.0
    name: str = "lidar"

    def __post_init__(self) -> None:
        if self.n_rings < 1 or self.n_columns < 1:
            raise ConfigError(
                f"lidar rings/columns must be ≥ 1, got {self.n_rings}×{self.n_columns}"
            )
        if not 0.0 < self.h_fov_deg <= 360.0:
            raise ConfigError(f"lidar.h_fov_deg must be in (0, 360], got {self.h_fov_deg}")
        if not -90.0 <= self.v_fov_min_deg <= self.v_fov_max_deg <= 90.0:
            raise ConfigError(
                f"lidar vertical field {self.v_fov_min_deg}…{self.v_fov_max_deg}° is invalid"
            )
        if not 0.0 <= self.min_range_m < self.max_range_m:
            raise ConfigError(
                f"lidar range limits {self.min_range_m}…{self.max_range_m} m are invalid"
            )
        if not self.range_noise_m >= 0.0:
            raise ConfigError(f"lidar.range_noise_m must be ≥ 0, got {self.range_noise_m}")
        if not 0.0 <= self.dropout < 1.0:
            raise ConfigError(f"lidar.dropout must be in [0, 1), got {self.dropout}")
        if not self.rate_hz > 0.0:
            raise ConfigError(f"lidar.rate_hz must be positive, got {self.rate_hz}")

    @classmethod
    def spinning64(cls) -> LidarModel:
        """A Velodyne HDL-64E-like spinning sensor: 64 × 1024, 360° × (−24.8° … +2°), 10 Hz.

        Range 1–120 m (the HDL-64E's rated range for cars and pavement), 2 cm range noise.
        """
        return cls(name="spinning64")

    @classmethod
    def luminar_iris(cls) -> LidarModel:
        """A Luminar-Iris-like forward sensor: 64 × 1024 over 120° × 26° (−18° … +8°), 10 Hz.

        Range 1–250 m, 2 cm range noise. The vertical field is pitched down so that most rings
        see the ground and the walls ahead, as mounted on the racing cars.
        """
        return cls(
            h_fov_deg=120.0,
            v_fov_min_deg=-18.0,
            v_fov_max_deg=8.0,
            max_range_m=250.0,
            name="luminar_iris",
        )

    @property
    def n_rays(self) -> int:
        """Rays per sweep (``n_rings · n_columns``)."""
        return self.n_rings * self.n_columns

    def elevations_rad(self) -> FloatArray:
        """Elevation (n_rings,) of each ring in radians, ring 0 the lowest."""
        return np.deg2rad(np.linspace(self.v_fov_min_deg, self.v_fov_max_deg, self.n_rings))

    def azimuths_rad(self) -> FloatArray:
        """Azimuth (n_columns,) of each column in radians (anticlockwise from +x), firing order."""
        step = np.deg2rad(self.h_fov_deg) / self.n_columns
        start = np.pi if self.h_fov_deg >= 360.0 else 0.5 * np.deg2rad(self.h_fov_deg)
        return np.asarray(start - (np.arange(self.n_columns) + 0.5) * step)

    def column_times(self) -> FloatArray:
        """Firing time (n_columns,) of each column in seconds after the sweep start."""
        return np.arange(self.n_columns) / (self.n_columns * self.rate_hz)

    def ray_directions(self) -> FloatArray:
        """Unit ray directions (n_rings · n_columns, 3) in the sensor frame, column-major.

        Ray ``k = column · n_rings + ring``: all rings of column 0 first (the column fired first),
        then column 1, and so on.
        """
        return np.array(_ray_table(self).directions.reshape(-1, 3))


@dataclass(frozen=True)
class _RayTable:
    """Per-model constants of ``cast_scan`` (computed once per model)."""

    directions: FloatArray  # (C, R, 3) sensor frame
    directions32: NDArray[np.float32]  # the same in float32, for the ray buffer
    ring: NDArray[np.int32]  # (C·R,)
    column: NDArray[np.int32]  # (C·R,)
    column_dt: FloatArray  # (C,)


@lru_cache(maxsize=16)
def _ray_table(model: LidarModel) -> _RayTable:
    el, az = model.elevations_rad(), model.azimuths_rad()
    horizontal = np.column_stack([np.cos(az), np.sin(az), np.zeros_like(az)])
    cos_el, sin_el = np.cos(el), np.sin(el)
    directions = cos_el[None, :, None] * horizontal[:, None, :]
    directions[..., 2] = sin_el[None, :]
    ring = np.tile(np.arange(model.n_rings, dtype=np.int32), model.n_columns)
    column = np.repeat(np.arange(model.n_columns, dtype=np.int32), model.n_rings)
    directions32 = directions.astype(np.float32)
    for a in (directions, directions32, ring, column):
        a.setflags(write=False)
    return _RayTable(directions, directions32, ring, column, model.column_times())


def _sensor_poses(pose_at: PoseSource, times: FloatArray, motion_distortion: bool) -> FloatArray:
    """Sensor poses (C, 4, 4) at the column times, or (1, 4, 4) for a static sweep."""
    if callable(pose_at):
        query = times if motion_distortion else times[:1]
        poses = np.asarray(pose_at(query), dtype=np.float64)
        if poses.shape == (4, 4) and len(query) == 1:
            poses = poses[None]
        if poses.shape != (len(query), 4, 4):
            raise ValueError(
                f"pose_at returned shape {poses.shape} for {len(query)} times; "
                f"expected ({len(query)}, 4, 4)"
            )
        return poses
    pose = np.asarray(pose_at, dtype=np.float64)
    if pose.shape != (4, 4):
        raise ValueError(f"pose must be a 4x4 matrix, got shape {pose.shape}")
    return pose[None]


def cast_scan(
    scene: Any,
    model: LidarModel,
    pose_at: PoseSource,
    rng: np.random.Generator,
    stamp: float = 0.0,
    index: int = 0,
    motion_distortion: bool = True,
) -> PointCloudScan:
    """Simulate one sweep of ``model`` in an Open3D ``RaycastingScene``; returns the scan.

    ``pose_at`` is the sensor pose (a 4×4 world-from-sensor matrix) for a static sensor, or a
    function of absolute times (K,) in seconds returning poses (K, 4, 4). Column j fires at
    ``stamp + j / (n_columns · rate_hz)``; with ``motion_distortion`` each column's rays leave
    from the pose at that time and each point is expressed in the sensor frame at its own firing
    time (as a driver delivers a sweep: motion-distorted, not de-skewed — the front-end de-skews
    with ``times``); without it every ray leaves from ``pose_at(stamp)``. Range
    noise, dropout (from ``rng``) and the range limits are applied; rays without a hit are dropped.
    The scan carries ``points`` (N, 3) metres, ``times`` (N,) seconds since ``stamp`` (the
    column's firing time), ``ring`` and ``column`` (N,) int32, ``stamp`` and ``index``; points are
    in column-major ray order (see ``LidarModel.ray_directions``).
    """
    import open3d as o3d

    tab = _ray_table(model)
    n_col, n_ring = model.n_columns, model.n_rings
    poses = _sensor_poses(pose_at, stamp + tab.column_dt, motion_distortion)
    rays = np.empty((n_col, n_ring, 6), dtype=np.float32)
    moving = len(poses) > 1
    # World directions: one (R, 3) @ (3, 3) product per column, written straight into the float32
    # ray buffer. Products this small run single-threaded in BLAS; one large product (all rays at
    # once) would wake OpenBLAS threads, which keep spinning afterwards and steal the cores that
    # Open3D casts on (it made static scans ~40 % slower on two cores).
    rot_t = np.swapaxes(poses[:, :3, :3], 1, 2).astype(np.float32)
    if not moving:
        rot_t = np.broadcast_to(rot_t, (n_col, 3, 3))
    np.matmul(tab.directions32, rot_t, out=rays[..., 3:])
    rays[..., :3] = poses[:, None, :3, 3]
    t_hit = scene.cast_rays(o3d.core.Tensor.from_numpy(rays.reshape(-1, 6)))["t_hit"].numpy()
    idx = np.flatnonzero(np.isfinite(t_hit))
    if model.dropout > 0.0:
        idx = idx[rng.random(len(idx)) >= model.dropout]
    r = np.take(t_hit, idx).astype(np.float64)
    if model.range_noise_m > 0.0:
        r += model.range_noise_m * rng.standard_normal(len(r))
    in_range = (r >= model.min_range_m) & (r <= model.max_range_m)
    idx, r = idx[in_range], r[in_range]
    col = np.take(tab.column, idx)
    # Each point in the sensor frame at its own firing time, as a driver delivers it: with a
    # moving sensor the sweep is motion-distorted (its columns come from different poses) and the
    # per-point ``times`` are what a de-skewing front-end needs.
    points = r[:, None] * np.take(tab.directions.reshape(-1, 3), idx, axis=0)
    return PointCloudScan(
        points=points,
        stamp=float(stamp),
        index=int(index),
        times=np.take(tab.column_dt, col),
        ring=np.take(tab.ring, idx),
        column=col,
    )
