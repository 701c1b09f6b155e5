"""A small box-street world and an in-memory LiDAR-inertial drive through it, for the LIO tests and
the speed benchmark when no generated drive (``adaptive-slam simulate-drive``) is at hand.

The world is a ground plane, box "buildings" set back 7–12 m from a closed rounded-rectangle path
on both sides (random sizes and gaps from ``seed``) and a few poles; the drive is
``sim.vehicle.simulate_drive`` along that path (a Drive with closed-form motion), the IMU
``sim.imu.simulate_imu`` at the LiDAR (its own frame, z up, g = 9.81) and the sweeps
``sim.lidar3d.cast_scan`` with motion distortion. It holds the same fields as the drive reader's
``LioSequence`` (stamps, ``scan(i)``, ``imu``, ``groundtruth`` at sweep-start stamps,
``sweep_period_s``), so the LIO system cannot tell them apart.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from adaptive_slam.datasets.pointcloud import PointCloudScan
from adaptive_slam.sim.imu import ImuData, ImuNoise, simulate_imu
from adaptive_slam.sim.lidar3d import LidarModel, cast_scan
from adaptive_slam.sim.vehicle import Drive, DriveConfig, simulate_drive

FloatArray = NDArray[np.float64]


@dataclass(eq=False)
class SyntheticLioSequence:
    """A simulated LiDAR-inertial drive held in memory (the ``LioSequence`` fields)."""

    stamps: FloatArray
    sweep_period_s: float
    imu: ImuData
    groundtruth: FloatArray | None
    scans: list[PointCloudScan] = field(repr=False)
    drive: Drive | None = field(default=None, repr=False)

    def __len__(self) -> int:
        return len(self.stamps)

    def scan(self, i: int) -> PointCloudScan:
        """Sweep ``i`` (sensor frame, motion-distorted, per-point ``times`` from its stamp)."""
        return self.scans[i]


def rounded_rectangle(
    width_m: float, height_m: float, radius_m: float, step_m: float = 1.0
) -> FloatArray:
    """Points (N, 2) of a closed rounded rectangle centred at the origin, anticlockwise,
    starting in the middle of its bottom side."""
    w, h, r = 0.5 * width_m - radius_m, 0.5 * height_m - radius_m, radius_m
    pts: list[FloatArray] = []
    corners = [(w, -h, -0.5 * np.pi), (w, h, 0.0), (-w, h, 0.5 * np.pi), (-w, -h, np.pi)]
    start = np.array([0.0, -h - r])
    for cx, cy, a0 in corners:
        end = np.array([cx + r * np.cos(a0), cy + r * np.sin(a0)])
        n = max(int(np.linalg.norm(end - start) / step_m), 1)
        pts.append(start + (end - start) * np.arange(n)[:, None] / n)
        arc = a0 + np.linspace(
            0.0, 0.5 * np.pi, max(int(0.5 * np.pi * r / step_m), 2), endpoint=False
        )
        pts.append(np.column_stack([cx + r * np.cos(arc), cy + r * np.sin(arc)]))
        start = np.array([cx + r * np.cos(a0 + 0.5 * np.pi), cy + r * np.sin(a0 + 0.5 * np.pi)])
    end = np.array([0.0, -h - r])
    n = max(int(np.linalg.norm(end - start) / step_m), 1)
    pts.append(start + (end - start) * np.arange(n)[:, None] / n)
    return np.concatenate(pts)


def _box(lo: FloatArray, hi: FloatArray, yaw: float) -> tuple[FloatArray, NDArray[np.int32]]:
    """Vertices (8, 3) and triangles (12, 3) of the box [lo, hi] turned by ``yaw`` about its
    centre."""
    c = 0.5 * (lo + hi)
    corners = (
        np.array(
            [[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]
        )
        - c
    )
    cy, sy = np.cos(yaw), np.sin(yaw)
    rot = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
    verts = corners @ rot.T + c
    faces = np.array(
        [
            [0, 1, 3],
            [0, 3, 2],
            [4, 6, 7],
            [4, 7, 5],
            [0, 4, 5],
            [0, 5, 1],
            [2, 3, 7],
            [2, 7, 6],
            [0, 2, 6],
            [0, 6, 4],
            [1, 5, 7],
            [1, 7, 3],
        ],
        dtype=np.int32,
    )
    return verts, faces


def street_scene(path_xy: FloatArray, seed: int = 0) -> Any:
    """An Open3D ``RaycastingScene``: ground at z = 0, boxes 7–12 m to both sides of the closed
    path ``path_xy`` (N, 2) every 6–14 m (none closer than 5 m to any point of the path) and a
    pole every ~25 m."""
    import open3d as o3d

    rng = np.random.default_rng(seed)
    seg = np.diff(np.vstack([path_xy, path_xy[:1]]), axis=0)
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(seg, axis=1))])
    verts: list[FloatArray] = []
    tris: list[NDArray[np.int32]] = []

    def add(v: FloatArray, f: NDArray[np.int32]) -> None:
        tris.append(f + sum(len(x) for x in verts))
        verts.append(v)

    lo, hi = path_xy.min(axis=0) - 80.0, path_xy.max(axis=0) + 80.0
    add(
        np.array(
            [[lo[0], lo[1], 0.0], [hi[0], lo[1], 0.0], [hi[0], hi[1], 0.0], [lo[0], hi[1], 0.0]]
        ),
        np.array([[0, 1, 2], [0, 2, 3]], dtype=np.int32),
    )
    pos = 0.0
    while pos < s[-1]:
        i = int(np.searchsorted(s, pos, side="right") - 1) % len(path_xy)
        p, d = path_xy[i], seg[i] / max(np.linalg.norm(seg[i]), 1e-9)
        normal = np.array([-d[1], d[0]])
        for side in (-1.0, 1.0):
            if rng.random() < 0.15:  # an open stretch
                continue
            depth, length, height = rng.uniform(4, 10), rng.uniform(4, 10), rng.uniform(3, 12)
            centre = p + side * normal * (rng.uniform(7, 12) + 0.5 * depth)
            if np.min(np.linalg.norm(path_xy - centre, axis=1)) < 0.5 * max(depth, length) + 5.0:
                continue
            yaw = float(np.arctan2(d[1], d[0]) + rng.uniform(-0.2, 0.2))
            half = np.array([0.5 * length, 0.5 * depth, 0.0])
            add(*_box(np.r_[centre, 0.0] - half, np.r_[centre, height] + half * [1, 1, 0], yaw))
        if rng.random() < 0.4:
            q = p + normal * rng.choice([-1.0, 1.0]) * rng.uniform(5, 6.5)
            add(*_box(np.r_[q - 0.15, 0.0], np.r_[q + 0.15, 5.0], 0.0))
        pos += rng.uniform(6, 14)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.core.Tensor.from_numpy(np.concatenate(verts).astype(np.float32)),
        o3d.core.Tensor.from_numpy(np.concatenate(tris).astype(np.uint32)),
    )
    return scene


def synthetic_drive(
    n_sweeps: int,
    seed: int = 0,
    lidar: LidarModel | None = None,
    speed_mps: float = 8.0,
    width_m: float = 120.0,
    height_m: float = 80.0,
    imu_rate_hz: float = 100.0,
    imu_noise: ImuNoise | None = None,
) -> SyntheticLioSequence:
    """``n_sweeps`` sweeps of ``lidar`` (default a 16 × 256 spinning sensor) at 10 Hz from a car
    at about ``speed_mps`` around a ``width_m`` × ``height_m`` rounded-rectangle block of the
    box-street world (``seed`` fixes world, drive, IMU and scan noise); the IMU at
    ``imu_rate_hz`` with ``imu_noise`` (default ADIS16448-like, see ``ImuNoise``)."""
    lidar = lidar or LidarModel(
        n_rings=16, n_columns=256, v_fov_min_deg=-24.8, v_fov_max_deg=2.0, max_range_m=80.0
    )
    path = rounded_rectangle(width_m, height_m, 15.0)
    config = DriveConfig(
        v_max_mps=speed_mps,
        v_min_mps=0.5 * speed_mps,
        a_lat_mps2=3.0,
        a_accel_mps2=1.5,
        a_brake_mps2=2.0,
        speed_scale_jitter=0.0,
        sensor_height_m=1.8,
        rate_hz=lidar.rate_hz,
        laps=3,
        smoothing_m=2.0,
    )
    rng = np.random.default_rng(seed)
    drive = simulate_drive(path, config, rng)
    period = 1.0 / lidar.rate_hz
    stamps = np.arange(n_sweeps, dtype=np.float64) * period
    if stamps[-1] + period > drive.times[-1]:
        raise ValueError(f"{n_sweeps} sweeps do not fit the {drive.times[-1]:.0f} s drive")
    # the IMU covers the sweeps (one sample period beyond the last sweep's end)
    window = Drive(**{**drive.__dict__, "times": np.array([0.0, stamps[-1] + 2 * period])})
    imu = simulate_imu(window, rate_hz=imu_rate_hz, noise=imu_noise, rng=rng)
    scene = street_scene(path, seed)
    scans = [
        cast_scan(scene, lidar, drive.pose_at, rng, stamp=float(t), index=i)
        for i, t in enumerate(stamps)
    ]
    return SyntheticLioSequence(stamps, period, imu, drive.pose_at(stamps), scans, drive)
