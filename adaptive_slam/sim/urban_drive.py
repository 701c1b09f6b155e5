"""Simulated LiDAR-inertial drives along recorded trajectories (``adaptive-slam simulate-drive``).

``simulate_urban_drive(poses, out, ...)``:

1. reads a KITTI ground-truth file (12 columns, or 13 with a leading time as in
   ``shared/data/kitti-poses``; without a time column the poses are 10 Hz), converts the camera-0
   poses into the LiDAR frame with the calibration ``Tr`` (velodyne → camera 0; default the KITTI
   sequence 00–02 ``Tr``), ``T_velo = Tr⁻¹ · T_cam · Tr``; the world frame is the first LiDAR
   pose's (x forward, z up, gravity (0, 0, −9.81));
2. fits a ``PoseSpline`` through them (cubic smoothing splines on position and yaw / pitch / roll:
   the recorded poses are noisy at the centimetre level, the spline's accelerations are physical)
   — the spline **is** the ground truth of the drive;
3. builds an ``UrbanWorld`` along the whole trajectory (so a prefix of a drive sees the same world
   as the full drive);
4. casts sweeps of a 64-beam HDL-64E-like LiDAR (``LidarModel.spinning64``: +2° … −24.8°,
   1024 columns, 1–120 m, 2 cm range noise) at exactly 10 Hz from the first pose time on, each
   column from the spline pose at its firing time (motion-distorted, as a driver delivers it);
5. samples a 100 Hz IMU at the LiDAR (``sim.imu.simulate_imu`` on the spline: ADIS16448-like
   white noise, bias random walk, turn-on biases; the true biases logged) over the sweeps;
6. writes the KITTI-style drive folder read by ``datasets.lio_sequence.read_lio_sequence``:
   ``velodyne/NNNNNN.bin`` (x, y, z, reflectance — reflectance is not simulated and is 0),
   ``times.txt`` (sweep start times), ``poses.txt`` (LiDAR-frame ground truth at those times,
   12 columns, no ``calib.txt``), ``imu.csv`` (measurements with the true biases) and
   ``drive.json`` (sensor model, IMU noise, seed, source, world statistics), as one set: written
   beside ``out`` and renamed onto it.

Random streams: world, LiDAR noise and IMU each from their own child of ``SeedSequence(seed)``,
so the same seed gives the same drive, and the first scans do not depend on ``frames``.
"""

from __future__ import annotations

import json
import shutil
import tempfile
import time
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from adaptive_slam.atomic import write_json
from adaptive_slam.datasets.kitti import (
    _replace_folder,
    camera_to_lidar_poses,
    read_calib_tr,
    write_kitti_folder,
)
from adaptive_slam.datasets.lio_sequence import GRAVITY_MPS2, SIMULATED_KIND
from adaptive_slam.datasets.pointcloud import PointCloudScan
from adaptive_slam.errors import ConfigError, InputFormatError, OutputError
from adaptive_slam.geometry.trajectory3d import read_kitti_poses
from adaptive_slam.sim.imu import ImuNoise, simulate_imu, write_imu_csv
from adaptive_slam.sim.lidar3d import LidarModel, cast_scan
from adaptive_slam.sim.pose_spline import PoseSpline
from adaptive_slam.sim.urban import UrbanConfig, UrbanWorld

FloatArray = NDArray[np.float64]

#: KITTI odometry sequences 00–02 ``Tr`` (velodyne → camera 0), from ``shared/data/README.md``.
KITTI_TR_00_02 = np.array(
    [
        [4.276802385584e-04, -9.999672484946e-01, -8.084491683471e-03, -1.198459927713e-02],
        [-7.210626507497e-03, 8.081198471645e-03, -9.999413164504e-01, -5.403984729748e-02],
        [9.999738645903e-01, 4.859485810390e-04, -7.206933692422e-03, -2.921968648686e-01],
        [0.0, 0.0, 0.0, 1.0],
    ]
)
IMU_RATE_HZ = 100.0


@dataclass(frozen=True)
class DrivePlan:
    """What a drive will hold, checked before any work: the spline, the sweep stamps and the
    source description."""

    spline: PoseSpline
    lidar_poses: FloatArray
    stamps: FloatArray
    lidar: LidarModel
    source: str


def plan_drive(
    poses: str | Path,
    frames: int | None = None,
    max_seconds: float | None = None,
    calib: str | Path | None = None,
    lidar: LidarModel | None = None,
) -> DrivePlan:
    """Read and check the inputs (``InputFormatError`` / ``ConfigError`` naming the file, line or
    flag) and decide the sweep stamps: every ``1 / rate_hz`` from the first pose time while a
    whole sweep fits before the last pose time, at most ``frames`` of them and within
    ``max_seconds`` of the start."""
    lidar = lidar or LidarModel.spinning64()
    if frames is not None and frames < 1:
        raise ConfigError(f"--frames: {frames} must be >= 1")
    if max_seconds is not None and not (np.isfinite(max_seconds) and max_seconds > 0):
        raise ConfigError(f"--max-seconds: {max_seconds} must be a positive number")
    path = Path(poses)
    traj = read_kitti_poses(path)
    if len(traj) < 5:
        raise InputFormatError(path, None, f"{len(traj)} poses; a drive needs at least 5")
    dt = np.diff(traj.times)
    if np.any(dt <= 0):
        raise InputFormatError(path, int(np.flatnonzero(dt <= 0)[0]) + 2, "times must increase")
    if not np.allclose(
        traj.poses[:, :3, :3] @ np.swapaxes(traj.poses[:, :3, :3], 1, 2), np.eye(3), atol=1e-3
    ):
        bad = np.flatnonzero(
            np.abs(
                traj.poses[:, :3, :3] @ np.swapaxes(traj.poses[:, :3, :3], 1, 2) - np.eye(3)
            ).max(axis=(1, 2))
            > 1e-3
        )
        raise InputFormatError(path, int(bad[0]) + 1, "the 3×3 block is not a rotation")
    tr = KITTI_TR_00_02
    if calib is not None:
        calib_path = Path(calib)
        if not calib_path.is_file():
            raise InputFormatError(calib_path, None, "file not found")
        found = read_calib_tr(calib_path)
        if found is None:
            raise InputFormatError(calib_path, None, "no 'Tr:' line")
        tr = found
    lidar_poses = camera_to_lidar_poses(traj.poses, tr)
    spline = PoseSpline.fit(traj.times, lidar_poses)
    period = 1.0 / lidar.rate_hz
    t0, t_end = float(traj.times[0]), float(traj.times[-1])
    n_fit = int(np.floor((t_end - t0) / period + 1e-9))  # sweeps that end by t_end
    n = n_fit
    if frames is not None:
        if frames > n_fit:
            raise ConfigError(
                f"--frames: {frames} sweeps do not fit; {path} holds {t_end - t0:.1f} s "
                f"({n_fit} sweeps at {lidar.rate_hz:g} Hz)"
            )
        n = frames
    if max_seconds is not None:
        n = min(n, max(1, int(np.floor(max_seconds / period + 1e-9))))
    stamps = np.asarray(t0 + period * np.arange(n), dtype=np.float64)
    return DrivePlan(spline, lidar_poses, stamps, lidar, str(path))


def _check_out(out: Path) -> None:
    """Refuse an ``out`` that is a file, or a non-empty folder that is not a drive."""
    if out.exists() and not out.is_dir():
        raise OutputError(f"output {out}: exists and is not a directory")
    if out.is_dir() and any(out.iterdir()) and not (out / "drive.json").is_file():
        raise OutputError(
            f"output {out}: a non-empty folder that is not a simulated drive (no drive.json); "
            "refusing to replace it"
        )
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        probe = tempfile.mkdtemp(prefix=f".{out.name}.probe.", dir=out.parent)
        Path(probe).rmdir()
    except OSError as exc:
        raise OutputError(f"output {out}: {exc.strerror or type(exc).__name__}") from None


def simulate_urban_drive(
    poses: str | Path,
    out: str | Path,
    frames: int | None = None,
    max_seconds: float | None = None,
    seed: int = 0,
    calib: str | Path | None = None,
    lidar: LidarModel | None = None,
    imu_noise: ImuNoise | None = None,
    urban: UrbanConfig | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> dict[str, Any]:
    """Simulate and write one drive (see the module docstring); returns the ``drive.json``
    record. Every input is checked before any work; ``progress(i, n)`` after each sweep."""
    if seed < 0:
        raise ConfigError(f"--seed: {seed} must be >= 0")
    out = Path(out)
    plan = plan_drive(poses, frames, max_seconds, calib, lidar)
    _check_out(out)
    noise = imu_noise or ImuNoise()
    noise.validate()
    urban = urban or UrbanConfig()
    world_ss, lidar_ss, imu_ss = np.random.SeedSequence(int(seed)).spawn(3)

    started = time.perf_counter()
    world = UrbanWorld.build(plan.lidar_poses[:, :3, 3], int(world_ss.generate_state(1)[0]), urban)
    world_s = time.perf_counter() - started
    period = 1.0 / plan.lidar.rate_hz
    stamps = plan.stamps
    window = plan.spline.window(float(stamps[0]), float(stamps[-1] + period))
    imu = simulate_imu(
        window,
        rate_hz=IMU_RATE_HZ,
        noise=noise,
        rng=np.random.default_rng(imu_ss),
        gravity=GRAVITY_MPS2,
    )
    rng = np.random.default_rng(lidar_ss)
    n_points: list[int] = []
    cast_started = time.perf_counter()

    def sweeps() -> Iterator[PointCloudScan]:
        for i, t in enumerate(stamps):
            scan = cast_scan(
                world.scene, plan.lidar, plan.spline.pose_at, rng, stamp=float(t), index=i
            )
            n_points.append(len(scan))
            if progress is not None:
                progress(i + 1, len(stamps))
            yield scan

    record: dict[str, Any] = {
        "kind": SIMULATED_KIND,
        "format_version": 1,
        "name": out.name,
        "source_poses": plan.source,
        "calib": None if calib is None else str(calib),
        "seed": int(seed),
        "frames": len(stamps),
        "sweep_period_s": period,
        "gravity_mps2": GRAVITY_MPS2,
        "lidar": asdict(plan.lidar),
        "imu_rate_hz": IMU_RATE_HZ,
        "imu_noise": asdict(noise),
        "imu_frame": "lidar (IMU at the LiDAR origin, axes aligned)",
        "poses_frame": "lidar (world = first LiDAR pose of the source, z up)",
        "reflectance": "not simulated (0)",
        "urban": {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(urban).items()},
        "world": {"triangles": len(world.triangles), **world.counts},
    }
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    try:
        staged = tmp / "drive"
        write_kitti_folder(staged, sweeps(), plan.spline.pose_at(stamps), stamps)
        cast_s = time.perf_counter() - cast_started
        write_imu_csv(staged / "imu.csv", imu)
        record["points_per_scan_mean"] = float(np.mean(n_points))
        record["timing_s"] = {"world": round(world_s, 3), "scans_and_write": round(cast_s, 3)}
        record["path_length_m"] = float(
            np.sum(np.linalg.norm(np.diff(plan.spline.pose_at(stamps)[:, :3, 3], axis=0), axis=1))
        )
        write_json(staged / "drive.json", record)
        _replace_folder(staged, out)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return json.loads(json.dumps(record))
