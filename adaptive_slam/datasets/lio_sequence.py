"""LiDAR-inertial sequences: one reader for simulated drives, KITTI-style folders and KITTI raw.

``read_lio_sequence(path)`` returns a ``LioSequence`` whatever the folder holds:

* a **KITTI-style drive** (what ``adaptive-slam simulate-drive`` writes, or a user's own folder
  in that layout)::

      DIR/velodyne/000000.bin …  float32 x y z reflectance per point (KITTI .bin)
      DIR/times.txt              sweep START time [s] of each scan, one a line
      DIR/poses.txt              optional ground truth: LiDAR-frame poses at those times,
                                 official 12-column row-major 3×4 [R | t] (NOT camera frame;
                                 there is no calib.txt)
      DIR/imu.csv                IMU in the LiDAR frame (``sim.imu.write_imu_csv`` columns:
                                 t_s, acc_xyz, gyro_xyz, acc_bias_xyz, gyro_bias_xyz)
      DIR/drive.json             optional: the simulator's record (LiDAR model, IMU noise,
                                 seed, source poses); with it rings and columns are exact

* a **KITTI raw drive** (synced + rectified layout), ``path`` being the drive folder::

      DATE/calib_imu_to_velo.txt           R: and T: of p_velo = R · p_imu + T
      DATE/DATE_drive_NNNN_sync/velodyne_points/data/0000000000.bin …
      DATE/DATE_drive_NNNN_sync/velodyne_points/timestamps.txt  (laser facing forward)
      DATE/DATE_drive_NNNN_sync/velodyne_points/timestamps_start.txt  (optional, sweep start)
      DATE/DATE_drive_NNNN_sync/oxts/data/0000000000.txt …   30 numbers a line
      DATE/DATE_drive_NNNN_sync/oxts/timestamps.txt

  (``calib_imu_to_velo.txt`` may also sit in the drive folder itself). The synced drives carry
  the OXTS unit at the LiDAR rate (10 Hz); the unsynced ``extract`` drives have it at 100 Hz, and
  the reader takes whatever rate the files have.

Conventions (every kind):

* Times in seconds. ``stamps[i]`` is the start of sweep ``i``; a point's ``times`` entry is
  seconds since that start. KITTI raw times are made relative to the first sweep start
  (``stamps[0] == 0``); a KITTI-style folder keeps the times of its ``times.txt``.
* LiDAR frame: x forward, y left, z up. The sensor spins clockwise seen from above starting
  behind the vehicle (the project's ``sim.lidar3d`` convention and the HDL-64E's), so a point's
  time follows from its azimuth (``sweep_fraction``): a .bin keeps no per-point times, and both
  the simulator's column order and this reader use that one function.
* World frame: gravity-aligned, z up, gravity ``(0, 0, -gravity_mps2)`` with 9.81 m/s².
  ``groundtruth[i]`` (4×4 world-from-LiDAR) is the LiDAR pose at ``stamps[i]``; it is not
  necessarily the identity at ``i = 0`` (KITTI raw: the origin is the first LiDAR position and
  the x axis its heading, roll and pitch kept; simulated drives: the first LiDAR pose of the
  KITTI sequence, which is the identity there by construction).
* IMU: ``imu.acc`` specific force (a car at rest reads about ``+9.81`` on z) and ``imu.gyro`` turn
  rate, both expressed in LiDAR axes (the reader applies the extrinsic rotation).
  ``imu_offset_m`` is the IMU's position in the LiDAR frame (its lever arm; zeros for simulated
  drives, whose IMU sits at the LiDAR). ``imu.acc_bias`` / ``gyro_bias`` hold the true biases when
  ``biases_known`` (simulated drives); for real data they are zeros and ``biases_known`` is False.
"""

from __future__ import annotations

import calendar
import json
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation, Slerp

from adaptive_slam.datasets.kitti import read_kitti_bin
from adaptive_slam.datasets.pointcloud import PointCloudScan
from adaptive_slam.errors import ConfigError, InputFormatError
from adaptive_slam.geometry.trajectory import load_numeric_rows
from adaptive_slam.geometry.trajectory3d import read_kitti_poses, read_times
from adaptive_slam.sim.imu import ImuData, read_imu_csv
from adaptive_slam.sim.lidar3d import LidarModel

FloatArray = NDArray[np.float64]

#: Standard gravity of every sequence's world frame [m/s²].
GRAVITY_MPS2 = 9.81
#: ``drive.json`` ``kind`` of a folder written by ``simulate-drive``.
SIMULATED_KIND = "simulated_drive"
#: Fields of one KITTI OXTS line.
OXTS_FIELDS = 30
_EARTH_RADIUS_M = 6378137.0


def sweep_fraction(points: NDArray[np.floating[Any]]) -> FloatArray:
    """Fraction [0, 1) of the sweep at which each point (N, 3) was fired, from its azimuth.

    The sweep starts behind the sensor (azimuth ±180°) and turns clockwise seen from above (left,
    forward, right), as ``LidarModel`` fires its columns: fraction ``((π − atan2(y, x)) mod 2π) /
    2π``. (kiss-icp's KITTI raw loader uses the same formula, ``0.5 (−atan2(y, x) / π + 1)``.)
    """
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    az = np.arctan2(p[:, 1], p[:, 0])
    frac = np.mod(np.pi - az, 2.0 * np.pi) / (2.0 * np.pi)
    return np.asarray(np.where(frac >= 1.0, 0.0, frac))


def azimuth_columns(points: NDArray[np.floating[Any]], n_columns: int) -> NDArray[np.int32]:
    """Column index (N,) of each point for a sensor with ``n_columns`` firings a sweep."""
    col = np.floor(sweep_fraction(points) * n_columns).astype(np.int64)
    return np.asarray(np.clip(col, 0, n_columns - 1), dtype=np.int32)


def elevation_rings(points: NDArray[np.floating[Any]], model: LidarModel) -> NDArray[np.int32]:
    """Ring index (N,) of each point for ``model``'s evenly spaced beams (nearest elevation)."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    el = np.rad2deg(np.arctan2(p[:, 2], np.hypot(p[:, 0], p[:, 1])))
    if model.n_rings == 1:
        return np.zeros(len(p), dtype=np.int32)
    step = (model.v_fov_max_deg - model.v_fov_min_deg) / (model.n_rings - 1)
    ring = np.rint((el - model.v_fov_min_deg) / step)
    return np.asarray(np.clip(ring, 0, model.n_rings - 1), dtype=np.int32)


@dataclass(eq=False)
class LioSequence:
    """A LiDAR-inertial sequence (see the module docstring for frames and units).

    ``name``; ``path`` the folder; ``kind`` ``'simulated_drive'``, ``'kitti_style'`` or
    ``'kitti_raw'``; ``stamps`` (K,) sweep start times [s]; ``sweep_period_s``; ``imu`` in the
    LiDAR frame; ``biases_known``; ``groundtruth`` (K, 4, 4) LiDAR poses at ``stamps`` or
    ``None``; ``imu_offset_m`` (3,) the IMU's position in the LiDAR frame; ``gravity_mps2``;
    ``lidar`` the sensor model when known (simulated drives), else ``None``. ``scan(i)`` reads
    sweep ``i`` from disk (lazily, nothing is cached) with per-point ``times`` always filled,
    ``ring`` and ``column`` when the sensor model is known, ``intensity`` the reflectance.
    """

    name: str
    path: Path
    kind: str
    stamps: FloatArray
    sweep_period_s: float
    imu: ImuData
    biases_known: bool
    groundtruth: FloatArray | None
    imu_offset_m: FloatArray = field(default_factory=lambda: np.zeros(3))
    gravity_mps2: float = GRAVITY_MPS2
    lidar: LidarModel | None = None
    scan_files: list[Path] = field(default_factory=list, repr=False)
    _decode: Callable[[Path], tuple[FloatArray, NDArray[np.float32]]] = field(
        default=read_kitti_bin, repr=False
    )

    def __len__(self) -> int:
        return len(self.stamps)

    def scan(self, i: int) -> PointCloudScan:
        """Sweep ``i`` (negative counts from the end) in the LiDAR frame, motion-distorted."""
        if not -len(self) <= i < len(self):
            raise IndexError(f"scan {i} out of range for {len(self)} scans")
        i %= len(self)
        points, intensity = self._decode(self.scan_files[i])
        frac = sweep_fraction(points)
        ring = column = None
        if self.lidar is not None:
            column = azimuth_columns(points, self.lidar.n_columns)
            ring = elevation_rings(points, self.lidar)
            # a column fires at its start: exactly the simulator's per-point time
            times = column / (self.lidar.n_columns * self.lidar.rate_hz)
        else:
            times = frac * self.sweep_period_s
        return PointCloudScan(
            points,
            stamp=float(self.stamps[i]),
            index=i,
            times=np.asarray(times, dtype=np.float64),
            ring=ring,
            column=column,
            intensity=intensity,
        )

    def __iter__(self) -> Iterator[PointCloudScan]:
        for i in range(len(self)):
            yield self.scan(i)


def read_lio_sequence(path: str | Path) -> LioSequence:
    """Read a simulated drive, a KITTI-style folder with ``imu.csv`` or a KITTI raw drive.

    The kind is detected from the folder: ``velodyne_points/`` and ``oxts/`` → KITTI raw;
    ``velodyne/`` → KITTI-style (a simulated drive when ``drive.json`` says so). Anything missing
    or malformed raises ``InputFormatError`` naming the file (and line), before any scan is read.
    """
    folder = Path(path)
    if not folder.is_dir():
        raise InputFormatError(folder, None, "not a folder")
    if (folder / "velodyne_points").is_dir() or (folder / "oxts").is_dir():
        return _read_kitti_raw(folder)
    if (folder / "velodyne").is_dir():
        return _read_kitti_style(folder)
    raise InputFormatError(
        folder,
        None,
        "neither a KITTI-style drive (velodyne/, times.txt, imu.csv) nor a KITTI raw drive "
        "(velodyne_points/, oxts/)",
    )


# --------------------------------------------------------------------------------------------------
# KITTI-style folders (simulate-drive's output)
# --------------------------------------------------------------------------------------------------


def _lidar_from_record(path: Path, record: dict[str, Any]) -> LidarModel:
    lidar = record.get("lidar")
    if not isinstance(lidar, dict):
        raise InputFormatError(path, None, "key 'lidar' missing or not a mapping")
    try:
        return LidarModel(**lidar)
    except (TypeError, ValueError, ConfigError) as exc:
        raise InputFormatError(path, None, f"key 'lidar': {exc}") from None


def _read_kitti_style(folder: Path) -> LioSequence:
    files = sorted((folder / "velodyne").glob("*.bin"))
    if not files:
        raise InputFormatError(folder / "velodyne", None, "no .bin scans")
    times_path = folder / "times.txt"
    stamps = read_times(times_path)
    if len(stamps) != len(files):
        raise InputFormatError(
            times_path, None, f"{len(stamps)} times but {len(files)} scans in {folder / 'velodyne'}"
        )
    if np.any(np.diff(stamps) <= 0):
        bad = int(np.flatnonzero(np.diff(stamps) <= 0)[0]) + 2
        raise InputFormatError(times_path, bad, "times must increase")
    imu = read_imu_csv(folder / "imu.csv")
    if len(imu) < 2 or np.any(np.diff(imu.times) <= 0):
        raise InputFormatError(folder / "imu.csv", None, "needs ≥ 2 samples in increasing time")
    groundtruth = None
    poses_path = folder / "poses.txt"
    if poses_path.is_file():
        groundtruth = read_kitti_poses(poses_path).poses
        if len(groundtruth) != len(files):
            raise InputFormatError(
                poses_path, None, f"{len(groundtruth)} poses but {len(files)} scans"
            )
    record_path = folder / "drive.json"
    record: dict[str, Any] = {}
    if record_path.is_file():
        try:
            record = json.loads(record_path.read_text(encoding="utf-8"))
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise InputFormatError(record_path, getattr(exc, "lineno", None), str(exc)) from None
        if not isinstance(record, dict):
            raise InputFormatError(record_path, None, "not a JSON object")
    simulated = record.get("kind") == SIMULATED_KIND
    lidar = None
    if simulated:
        lidar = _lidar_from_record(record_path, record)
        period = 1.0 / lidar.rate_hz
    else:
        period = float(np.median(np.diff(stamps))) if len(stamps) > 1 else 0.1
    return LioSequence(
        name=str(record.get("name", folder.name)),
        path=folder,
        kind=SIMULATED_KIND if simulated else "kitti_style",
        stamps=stamps,
        sweep_period_s=period,
        imu=imu,
        biases_known=simulated,
        groundtruth=groundtruth,
        gravity_mps2=float(record.get("gravity_mps2", GRAVITY_MPS2)),
        lidar=lidar,
        scan_files=files,
    )


# --------------------------------------------------------------------------------------------------
# KITTI raw drives
# --------------------------------------------------------------------------------------------------


def read_kitti_timestamps(path: Path) -> FloatArray:
    """KITTI raw ``timestamps.txt`` (``2011-09-26 13:02:25.964389445`` a line) → (N,) seconds
    since the epoch (UTC, nanoseconds kept as far as float64 allows). A malformed line raises
    ``InputFormatError`` naming file and line."""
    if not path.is_file():
        raise InputFormatError(path, None, "file not found")
    out: list[float] = []
    with open(path, encoding="utf-8", errors="replace") as handle:
        for lineno, line in enumerate(handle, start=1):
            text = line.strip()
            if not text:
                continue
            whole, _, frac = text.partition(".")
            try:
                base = datetime.strptime(whole, "%Y-%m-%d %H:%M:%S")
                if frac and not frac.isdigit():
                    raise ValueError(f"fraction {frac!r}")
                seconds = calendar.timegm(base.timetuple()) + (float("0." + frac) if frac else 0.0)
            except ValueError as exc:
                raise InputFormatError(
                    path, lineno, f"not a 'YYYY-MM-DD hh:mm:ss.fffffffff' time ({exc})"
                ) from None
            out.append(seconds)
    if not out:
        raise InputFormatError(path, None, "no timestamps in file")
    return np.asarray(out, dtype=np.float64)


def read_calib_imu_to_velo(path: Path) -> FloatArray:
    """``calib_imu_to_velo.txt`` → T_velo_imu (4, 4) with ``p_velo = R · p_imu + T``."""
    if not path.is_file():
        raise InputFormatError(path, None, "file not found")
    found: dict[str, list[float]] = {}
    with open(path, encoding="utf-8", errors="replace") as handle:
        for lineno, line in enumerate(handle, start=1):
            key, _, rest = line.partition(":")
            key = key.strip()
            if key not in ("R", "T"):
                continue
            want = 9 if key == "R" else 3
            try:
                values = [float(v) for v in rest.split()]
            except ValueError as exc:
                raise InputFormatError(
                    path, lineno, f"non-numeric value in {key} ({exc})"
                ) from None
            if len(values) != want or not np.all(np.isfinite(values)):
                raise InputFormatError(path, lineno, f"{key} needs {want} finite numbers")
            found[key] = values
    for key in ("R", "T"):
        if key not in found:
            raise InputFormatError(path, None, f"no '{key}:' line")
    out = np.eye(4)
    out[:3, :3] = np.reshape(found["R"], (3, 3))
    out[:3, 3] = found["T"]
    if not np.allclose(out[:3, :3] @ out[:3, :3].T, np.eye(3), atol=1e-4):
        raise InputFormatError(path, None, "R is not a rotation matrix")
    return out


def oxts_poses(oxts: FloatArray) -> FloatArray:
    """IMU poses (N, 4, 4) from OXTS rows (N, ≥ 6: lat, lon, alt, roll, pitch, yaw) in a local
    Mercator frame (x east, y north, z up, metres), as the KITTI devkit's ``convertOxtsToPose``
    computes them (``latToScale``, ``latlonToMercator``, ``R = Rz(yaw) Ry(pitch) Rx(roll)``)
    before its normalisation by the first pose. Written here because the devkit is MATLAB and
    the pykitti copy is not a maintained dependency of this project."""
    lat, lon, alt = oxts[:, 0], oxts[:, 1], oxts[:, 2]
    scale = np.cos(np.deg2rad(lat[0]))
    mx = scale * np.deg2rad(lon) * _EARTH_RADIUS_M
    my = scale * _EARTH_RADIUS_M * np.log(np.tan(np.deg2rad(90.0 + lat) / 2.0))
    rot = Rotation.from_euler("ZYX", oxts[:, [5, 4, 3]]).as_matrix()
    poses = np.tile(np.eye(4), (len(oxts), 1, 1))
    poses[:, :3, :3] = rot
    poses[:, :3, 3] = np.column_stack([mx, my, alt])
    return poses


def interpolate_poses(times: FloatArray, poses: FloatArray, query: FloatArray) -> FloatArray:
    """Poses at ``query``: positions linear (extrapolated past the ends), rotations by Slerp
    (held at the end values outside ``times``)."""
    out = np.tile(np.eye(4), (len(query), 1, 1))
    if len(times) == 1:
        out[:] = poses[0]
        return out
    for k in range(3):
        pos = poses[:, k, 3]
        inside = np.interp(query, times, pos)
        lo = pos[0] + (query - times[0]) * (pos[1] - pos[0]) / (times[1] - times[0])
        hi = pos[-1] + (query - times[-1]) * (pos[-1] - pos[-2]) / (times[-1] - times[-2])
        out[:, k, 3] = np.where(query < times[0], lo, np.where(query > times[-1], hi, inside))
    slerp = Slerp(times, Rotation.from_matrix(poses[:, :3, :3]))
    out[:, :3, :3] = slerp(np.clip(query, times[0], times[-1])).as_matrix()
    return out


def _read_kitti_raw(folder: Path) -> LioSequence:
    velo_dir = folder / "velodyne_points"
    data_dir = velo_dir / "data"
    files = sorted(data_dir.glob("*.bin")) if data_dir.is_dir() else []
    if not files:
        raise InputFormatError(data_dir, None, "no .bin scans (KITTI raw velodyne_points/data)")
    forward = read_kitti_timestamps(velo_dir / "timestamps.txt")
    if len(forward) != len(files):
        raise InputFormatError(
            velo_dir / "timestamps.txt", None, f"{len(forward)} times but {len(files)} scans"
        )
    period = float(np.median(np.diff(forward))) if len(forward) > 1 else 0.1
    start_path = velo_dir / "timestamps_start.txt"
    if start_path.is_file():
        starts = read_kitti_timestamps(start_path)
        if len(starts) != len(files):
            raise InputFormatError(start_path, None, f"{len(starts)} times but {len(files)} scans")
    else:
        # timestamps.txt is when the laser faces forward, half a turn into the sweep
        starts = forward - 0.5 * period

    oxts_dir = folder / "oxts"
    oxts_times = read_kitti_timestamps(oxts_dir / "timestamps.txt")
    oxts_files = sorted((oxts_dir / "data").glob("*.txt"))
    if len(oxts_files) != len(oxts_times):
        raise InputFormatError(
            oxts_dir / "timestamps.txt",
            None,
            f"{len(oxts_times)} times but {len(oxts_files)} files in {oxts_dir / 'data'}",
        )
    if np.any(np.diff(oxts_times) <= 0):
        bad = int(np.flatnonzero(np.diff(oxts_times) <= 0)[0]) + 2
        raise InputFormatError(oxts_dir / "timestamps.txt", bad, "times must increase")
    rows = []
    for f in oxts_files:
        row = load_numeric_rows(f, (OXTS_FIELDS,), f"OXTS ({OXTS_FIELDS} fields)")
        if len(row) != 1:
            raise InputFormatError(f, None, f"{len(row)} lines, expected 1")
        rows.append(row[0])
    oxts = np.asarray(rows)

    calib = folder / "calib_imu_to_velo.txt"
    if not calib.is_file():
        calib = folder.parent / "calib_imu_to_velo.txt"
    t_velo_imu = read_calib_imu_to_velo(calib)
    r_vi = t_velo_imu[:3, :3]

    origin = float(starts[0])
    stamps = starts - origin
    t_imu = oxts_times - origin
    acc = oxts[:, 11:14] @ r_vi.T
    gyro = oxts[:, 17:20] @ r_vi.T
    zeros = np.zeros_like(acc)
    imu = ImuData(times=t_imu, acc=acc, gyro=gyro, acc_bias=zeros, gyro_bias=zeros.copy())

    # LiDAR poses in the Mercator frame, then a gravity-aligned world at the first LiDAR position
    # with x along its heading
    t_world_velo = oxts_poses(oxts) @ np.linalg.inv(t_velo_imu)
    at_stamps = interpolate_poses(t_imu, t_world_velo, stamps)
    first = at_stamps[0]
    yaw0 = float(np.arctan2(first[1, 0], first[0, 0]))
    g = np.eye(4)
    g[:3, :3] = Rotation.from_euler("z", -yaw0).as_matrix()
    g[:3, 3] = -g[:3, :3] @ first[:3, 3]
    groundtruth = g @ at_stamps

    return LioSequence(
        name=folder.name,
        path=folder,
        kind="kitti_raw",
        stamps=stamps,
        sweep_period_s=period,
        imu=imu,
        biases_known=False,
        groundtruth=groundtruth,
        imu_offset_m=np.array(t_velo_imu[:3, 3]),
        scan_files=files,
    )
