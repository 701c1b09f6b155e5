"""Spatial trajectories (4×4 poses with timestamps) and their file formats (TUM and KITTI).

TUM: one pose a line, ``t x y z qx qy qz qw`` (Hamilton quaternion, scalar last). KITTI: the
row-major 3×4 matrix ``[R | t]`` (12 numbers) a line, optionally preceded by a timestamp column (13
numbers, the layout of the shared ``kitti-poses`` files). Readers name the file and line of every
malformed entry (``InputFormatError``). The poses are whatever frame the file holds; converting
KITTI camera-0 poses into the LiDAR frame is ``adaptive_slam.datasets.kitti``'s job.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

from adaptive_slam.atomic import atomic_open
from adaptive_slam.errors import InputFormatError
from adaptive_slam.geometry import se3
from adaptive_slam.geometry.trajectory import load_numeric_rows

FloatArray = NDArray[np.float64]


@dataclass(eq=False)
class Trajectory3D:
    """Timestamped spatial poses: ``times`` (N,) in seconds, ``poses`` (N, 4, 4) float64.

    Each pose maps points of the moving frame into the world frame (``se3`` convention). The
    constructor checks the shapes and that the last row of every pose is ``[0, 0, 0, 1]``; it does
    not re-orthonormalise rotations (files with 7 significant digits are slightly off).
    """

    times: FloatArray
    poses: FloatArray

    def __post_init__(self) -> None:
        self.times = np.asarray(self.times, dtype=np.float64).reshape(-1)
        self.poses = np.asarray(self.poses, dtype=np.float64)
        if self.poses.ndim != 3 or self.poses.shape[1:] != (4, 4):
            raise ValueError(f"poses must have shape (N, 4, 4), got {self.poses.shape}")
        if len(self.times) != len(self.poses):
            raise ValueError(f"{len(self.times)} times but {len(self.poses)} poses in trajectory")
        if not np.allclose(self.poses[:, 3, :], [0.0, 0.0, 0.0, 1.0]):
            raise ValueError("the last row of every pose must be [0, 0, 0, 1]")

    def __len__(self) -> int:
        return len(self.poses)

    @property
    def positions(self) -> FloatArray:
        """Positions (N, 3) in metres."""
        return np.asarray(self.poses[:, :3, 3], dtype=np.float64)

    @property
    def yaw(self) -> FloatArray:
        """Heading (N,) in radians: angle of the moving frame's x axis in the world x-y plane."""
        return np.arctan2(self.poses[:, 1, 0], self.poses[:, 0, 0])

    @property
    def ypr(self) -> FloatArray:
        """Yaw, pitch, roll (N, 3) in radians (intrinsic Z-Y-X, as ``se3.ypr``)."""
        return se3.ypr(self.poses)

    @property
    def path_length_m(self) -> float:
        """Length of the polyline through the positions, in metres."""
        if len(self) < 2:
            return 0.0
        return float(np.linalg.norm(np.diff(self.positions, axis=0), axis=1).sum())

    def quaternions(self) -> FloatArray:
        """Unit quaternions (N, 4) as ``qx qy qz qw`` of the rotations (nearest rotation taken)."""
        return np.asarray(Rotation.from_matrix(self.poses[:, :3, :3]).as_quat(), dtype=np.float64)

    def write_tum(self, path: str | Path) -> None:
        """Write ``t x y z qx qy qz qw`` lines with a ``#`` header, atomically."""
        rows = np.column_stack([self.times, self.positions, self.quaternions()])
        with atomic_open(path) as handle:
            handle.write("# t x y z qx qy qz qw\n")
            np.savetxt(handle, rows, fmt="%.9f")

    def write_kitti(self, path: str | Path, *, with_times: bool = False) -> None:
        """Write the row-major 3×4 ``[R | t]`` of each pose (12 numbers a line), atomically.

        With ``with_times`` a leading time column is written (13 numbers, the shared-data layout);
        the official KITTI ``poses/NN.txt`` format has none.
        """
        rows = self.poses[:, :3, :].reshape(len(self), 12)
        if with_times:
            rows = np.column_stack([self.times, rows])
        with atomic_open(path) as handle:
            np.savetxt(handle, rows, fmt="%.12e")


def read_times(path: str | Path) -> FloatArray:
    """Read a KITTI-style ``times.txt`` (one time in seconds a line) → (N,) float64.

    Blank and ``#`` lines are skipped; a non-numeric line or one with several columns raises
    ``InputFormatError`` naming file and line.
    """
    return load_numeric_rows(Path(path), (1,), "times")[:, 0]


def read_tum3d(path: str | Path) -> Trajectory3D:
    """Read a TUM file (``t x y z qx qy qz qw`` a line) into a ``Trajectory3D``.

    Quaternions are normalised; a quaternion of (near) zero norm raises ``InputFormatError`` naming
    file and line, as do non-numeric values and wrong column counts.
    """
    path = Path(path)
    rows = load_numeric_rows(path, (8,), "TUM poses")
    quat = rows[:, 4:8]
    norms = np.linalg.norm(quat, axis=1)
    bad = np.flatnonzero(norms < 1e-9)
    if len(bad):
        raise InputFormatError(path, _data_line(path, int(bad[0])), "zero-norm quaternion")
    rot = Rotation.from_quat(quat / norms[:, None]).as_matrix()
    return Trajectory3D(rows[:, 0], se3.make_pose(rot, rows[:, 1:4]))


def read_kitti_poses(
    path: str | Path, times: ArrayLike | str | Path | None = None, *, rate_hz: float = 10.0
) -> Trajectory3D:
    """Read KITTI poses (12 numbers a line, or 13 with a leading time) into a ``Trajectory3D``.

    Times come from, in order: ``times`` (an array, or the path of a ``times.txt``), the leading
    time column of a 13-column file, else ``index / rate_hz`` (KITTI's LiDAR runs at 10 Hz). A time
    count that differs from the pose count raises ``InputFormatError`` naming both files.
    """
    path = Path(path)
    rows = load_numeric_rows(path, (12, 13), "KITTI poses")
    if rows.shape[1] == 13:
        file_times, mats = rows[:, 0], rows[:, 1:]
    else:
        file_times, mats = np.arange(len(rows), dtype=np.float64) / rate_hz, rows
    poses = np.zeros((len(rows), 4, 4))
    poses[:, :3, :] = mats.reshape(-1, 3, 4)
    poses[:, 3, 3] = 1.0
    if times is None:
        t = file_times
    elif isinstance(times, (str, Path)):
        t = read_times(times)
        if len(t) != len(poses):
            raise InputFormatError(
                path, None, f"{len(poses)} poses but {len(t)} times in {Path(times)}"
            )
    else:
        t = np.asarray(times, dtype=np.float64).reshape(-1)
        if len(t) != len(poses):
            raise InputFormatError(path, None, f"{len(poses)} poses but {len(t)} times given")
    return Trajectory3D(t, poses)


def _data_line(path: Path, index: int) -> int | None:
    """1-based file line of the ``index``-th data row (blank and ``#`` lines skipped)."""
    seen = -1
    with open(path) as handle:
        for lineno, line in enumerate(handle, start=1):
            text = line.strip()
            if text and not text.startswith("#"):
                seen += 1
                if seen == index:
                    return lineno
    return None
