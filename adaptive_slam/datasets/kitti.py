"""KITTI-odometry-style LiDAR folders: writer and reader.

Layout (one sequence)::

    folder/velodyne/000000.bin …   float32 x y z intensity per point, little-endian, 16 bytes each
    folder/times.txt               one sweep time in seconds a line
    folder/poses.txt               optional: row-major 3×4 [R | t] a line (12 numbers)
    folder/calib.txt               optional (real KITTI): ``Tr:`` = velodyne → camera-0 (12 numbers)

Frames. Folders written here hold poses of the LiDAR (``poses.txt`` in the LiDAR frame). The real
KITTI ground truth ``poses/NN.txt`` holds poses of camera 0 (x right, y down, z forward) in the
first camera frame; when the folder has a ``calib.txt`` with a ``Tr:`` line, ``KittiFolder``
converts them into the LiDAR frame, ``T_velo = Tr⁻¹ · T_cam · Tr`` (x forward, y left, z up, the
first pose the identity). The real layout ``sequences/NN/{velodyne,times.txt,calib.txt}`` with
``poses/NN.txt`` elsewhere is read by passing ``poses_path=``.

A ``.bin`` keeps no per-point times, rings or columns: scans read back have ``times``, ``ring``
and ``column`` ``None`` (the LiDAR front-end then estimates rings from elevation); missing
intensities are written as 0.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Iterable, Iterator
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from adaptive_slam.atomic import atomic_open, atomic_path
from adaptive_slam.datasets.pointcloud import PointCloudScan
from adaptive_slam.errors import InputFormatError
from adaptive_slam.geometry.trajectory3d import read_kitti_poses, read_times

FloatArray = NDArray[np.float64]

#: Bytes of one point in a KITTI ``.bin``: four float32 (x, y, z, intensity).
POINT_BYTES = 16


def camera_to_lidar_poses(cam_poses: ArrayLike, tr_velo_to_cam: ArrayLike) -> FloatArray:
    """KITTI camera-0 poses (N, 4, 4) → LiDAR poses (N, 4, 4): ``T_velo = Tr⁻¹ · T_cam · Tr``.

    ``tr_velo_to_cam`` (4, 4) or (3, 4) maps LiDAR points into the camera-0 frame (calib ``Tr``).
    """
    tr = _as_4x4(tr_velo_to_cam)
    # a true inverse, not the transpose: KITTI's printed Tr is orthonormal only to ~1e-7, and the
    # transpose would leave the first pose 2e-7 off the identity
    return np.asarray(np.linalg.inv(tr) @ np.asarray(cam_poses, dtype=np.float64) @ tr)


def lidar_to_camera_poses(lidar_poses: ArrayLike, tr_velo_to_cam: ArrayLike) -> FloatArray:
    """Inverse of ``camera_to_lidar_poses``: ``T_cam = Tr · T_velo · Tr⁻¹``, (N, 4, 4)."""
    tr = _as_4x4(tr_velo_to_cam)
    return np.asarray(tr @ np.asarray(lidar_poses, dtype=np.float64) @ np.linalg.inv(tr))


def _as_4x4(matrix: ArrayLike) -> FloatArray:
    m = np.asarray(matrix, dtype=np.float64)
    if m.shape == (4, 4):
        return m
    if m.size == 12:
        out = np.eye(4)
        out[:3, :] = m.reshape(3, 4)
        return out
    raise ValueError(f"expected a 3×4 or 4×4 matrix, got shape {m.shape}")


def read_calib_tr(path: str | Path) -> FloatArray | None:
    """The ``Tr:`` (velodyne → camera 0) matrix (4, 4) of a KITTI ``calib.txt``, ``None`` if absent.

    A ``Tr:`` line without 12 numbers raises ``InputFormatError`` naming file and line.
    """
    path = Path(path)
    with open(path, encoding="utf-8", errors="replace", newline="\n") as handle:
        for lineno, line in enumerate(handle, start=1):
            key, _, rest = line.partition(":")
            if key.strip() != "Tr":
                continue
            try:
                values = [float(v) for v in rest.split()]
            except ValueError as exc:
                raise InputFormatError(path, lineno, f"non-numeric value in Tr ({exc})") from None
            if len(values) != 12 or not np.all(np.isfinite(values)):
                raise InputFormatError(path, lineno, f"Tr needs 12 finite numbers, got {values}")
            return _as_4x4(values)
    return None


def read_kitti_bin(path: str | Path) -> tuple[FloatArray, NDArray[np.float32]]:
    """Points (N, 3) float64 and intensities (N,) float32 of one KITTI ``.bin`` sweep.

    A size that is not a multiple of 16 bytes raises ``InputFormatError`` naming the file.
    """
    path = Path(path)
    size = path.stat().st_size
    if size % POINT_BYTES:
        raise InputFormatError(
            path, None, f"size {size} bytes is not a multiple of {POINT_BYTES} (x y z i float32)"
        )
    raw = np.fromfile(path, dtype="<f4").reshape(-1, 4)
    return raw[:, :3].astype(np.float64), np.ascontiguousarray(raw[:, 3], dtype=np.float32)


def write_kitti_folder(
    folder: str | Path,
    scans: Iterable[PointCloudScan],
    poses: ArrayLike | None = None,
    times: ArrayLike | None = None,
    *,
    overwrite: bool = False,
) -> Path:
    """Write scans as a KITTI folder (``velodyne/NNNNNN.bin``, ``times.txt``, ``poses.txt``).

    ``poses`` (N, 4, 4) are LiDAR poses (written as 3×4 rows, in the LiDAR frame); ``times`` (N,)
    seconds, default each scan's ``stamp``. Everything is written into a temporary folder beside
    ``folder`` and renamed onto it at the end, so a failure leaves no partial folder. An existing
    non-empty ``folder`` raises ``FileExistsError`` unless ``overwrite``. Points are stored as
    float32 (about 1e-7 relative precision); per-point times, rings and columns are dropped.
    Returns the folder's path.
    """
    target = Path(folder)
    if target.exists() and not target.is_dir():
        raise FileExistsError(f"{target} exists and is not a folder")
    if target.is_dir() and any(target.iterdir()) and not overwrite:
        raise FileExistsError(f"{target} is not empty; pass overwrite=True to replace it")
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.", dir=target.parent))
    try:
        velodyne = tmp / "velodyne"
        velodyne.mkdir()
        stamps: list[float] = []
        for i, scan in enumerate(scans):
            n = len(scan)
            raw = np.zeros((n, 4), dtype="<f4")
            raw[:, :3] = scan.points
            if scan.intensity is not None:
                raw[:, 3] = scan.intensity
            with atomic_path(velodyne / f"{i:06d}.bin") as part:
                raw.tofile(part)
            stamps.append(float(scan.stamp))
        n_scans = len(stamps)
        if n_scans == 0:
            raise ValueError("no scans to write")
        t = np.asarray(stamps) if times is None else np.asarray(times, dtype=np.float64)
        if t.shape != (n_scans,):
            raise ValueError(f"{t.size} times for {n_scans} scans")
        with atomic_open(tmp / "times.txt") as handle:
            np.savetxt(handle, t.reshape(-1, 1), fmt="%.9f")
        if poses is not None:
            p = np.asarray(poses, dtype=np.float64)
            if p.shape != (n_scans, 4, 4):
                raise ValueError(f"poses must have shape ({n_scans}, 4, 4), got {p.shape}")
            with atomic_open(tmp / "poses.txt") as handle:
                np.savetxt(handle, p[:, :3, :].reshape(n_scans, 12), fmt="%.12e")
        # mkdtemp makes the folder 0700; give it the permissions a plain mkdir would
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o777 & ~umask)
        _replace_folder(tmp, target)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp)
    return target


def _replace_folder(new: Path, target: Path) -> None:
    """Rename ``new`` onto ``target``; an existing ``target`` is moved aside first, then deleted."""
    if not target.exists():
        os.replace(new, target)
        return
    trash = Path(tempfile.mkdtemp(prefix=f".{target.name}.old.", dir=target.parent))
    trash.rmdir()
    os.replace(target, trash)
    try:
        os.replace(new, target)
    except BaseException:
        os.replace(trash, target)
        raise
    shutil.rmtree(trash, ignore_errors=True)


class KittiFolder:
    """Read a KITTI-style LiDAR folder (see the module docstring): a sequence of ``PointCloudScan``.

    ``folder`` holds ``velodyne/*.bin`` (sorted by name) and ``times.txt`` (else stamps are
    ``index / rate_hz``); ``poses_path`` (default ``folder/poses.txt`` when present) holds 12- or
    13-column KITTI poses, converted from camera 0 into the LiDAR frame when ``folder/calib.txt``
    has a ``Tr:`` line. ``poses`` (N, 4, 4) in the LiDAR frame or ``None``; ``times`` (N,) seconds.
    Count mismatches raise ``InputFormatError`` naming both files; scans are read lazily.
    """

    def __init__(
        self, folder: str | Path, poses_path: str | Path | None = None, *, rate_hz: float = 10.0
    ) -> None:
        self.folder = Path(folder)
        velodyne = self.folder / "velodyne"
        if not velodyne.is_dir():
            raise InputFormatError(self.folder, None, "no velodyne/ folder of .bin scans")
        self.files = sorted(velodyne.glob("*.bin"))
        n = len(self.files)

        times_path = self.folder / "times.txt"
        if times_path.is_file():
            self.times = read_times(times_path)
            if len(self.times) != n:
                raise InputFormatError(
                    times_path, None, f"{len(self.times)} times but {n} scans in {velodyne}"
                )
        else:
            self.times = np.arange(n, dtype=np.float64) / rate_hz

        calib = self.folder / "calib.txt"
        self.tr_velo_to_cam: FloatArray | None = read_calib_tr(calib) if calib.is_file() else None

        if poses_path is None and (self.folder / "poses.txt").is_file():
            poses_path = self.folder / "poses.txt"
        self.poses_path = None if poses_path is None else Path(poses_path)
        self.poses: FloatArray | None = None
        if self.poses_path is not None:
            raw = read_kitti_poses(self.poses_path).poses
            if len(raw) != n:
                raise InputFormatError(
                    self.poses_path, None, f"{len(raw)} poses but {n} scans in {velodyne}"
                )
            if self.tr_velo_to_cam is not None:
                raw = camera_to_lidar_poses(raw, self.tr_velo_to_cam)
            self.poses = raw

    def __len__(self) -> int:
        return len(self.files)

    def __getitem__(self, index: int) -> PointCloudScan:
        """Scan ``index`` (negative counts from the end): points, intensity, stamp, index."""
        if not -len(self) <= index < len(self):
            raise IndexError(f"scan {index} out of range for {len(self)} scans")
        i = index % len(self)
        points, intensity = read_kitti_bin(self.files[i])
        return PointCloudScan(points, stamp=float(self.times[i]), index=i, intensity=intensity)

    def __iter__(self) -> Iterator[PointCloudScan]:
        for i in range(len(self)):
            yield self[i]
