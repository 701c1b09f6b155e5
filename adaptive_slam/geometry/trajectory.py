"""Planar trajectories and their file formats (TUM and KITTI).

TUM: one pose a line, ``t x y z qx qy qz qw``. KITTI: the row-major 3×4 matrix ``[R | t]`` (12
numbers)
a line, optionally preceded by a timestamp column (13 numbers). A planar pose maps to z = 0 and a
yaw
quaternion; reading a 3D file keeps x, y and the yaw.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from adaptive_slam.atomic import atomic_open
from adaptive_slam.errors import InputFormatError
from adaptive_slam.geometry.se2 import wrap_angle


@dataclass
class Trajectory2D:
    """Timestamped planar poses: ``timestamps`` (N,) in s, ``poses`` (N, 3) as [x, y, theta]."""

    timestamps: NDArray[np.float64]
    poses: NDArray[np.float64]

    def __post_init__(self) -> None:
        self.timestamps = np.asarray(self.timestamps, dtype=float).reshape(-1)
        self.poses = np.asarray(self.poses, dtype=float).reshape(-1, 3)
        if len(self.timestamps) != len(self.poses):
            raise ValueError(
                f"{len(self.timestamps)} timestamps but {len(self.poses)} poses in trajectory"
            )

    def __len__(self) -> int:
        return len(self.poses)

    @property
    def path_length_m(self) -> float:
        """Length of the polyline through the positions, in metres."""
        if len(self) < 2:
            return 0.0
        return float(np.linalg.norm(np.diff(self.poses[:, :2], axis=0), axis=1).sum())


def yaw_quaternion(theta: NDArray[np.float64]) -> NDArray[np.float64]:
    """Quaternions (qx, qy, qz, qw) of rotations by ``theta`` about z, shape (N, 4)."""
    half = 0.5 * np.asarray(theta, dtype=float)
    zeros = np.zeros_like(half)
    return np.stack([zeros, zeros, np.sin(half), np.cos(half)], axis=1)


def write_tum(path: str | Path, trajectory: Trajectory2D) -> None:
    """Write ``t x y z qx qy qz qw`` lines (z = 0), atomically."""
    quat = yaw_quaternion(trajectory.poses[:, 2])
    rows = np.column_stack(
        [trajectory.timestamps, trajectory.poses[:, :2], np.zeros(len(trajectory)), quat]
    )
    with atomic_open(path) as handle:
        handle.write("# t x y z qx qy qz qw\n")
        np.savetxt(handle, rows, fmt="%.9f")


def write_kitti(path: str | Path, trajectory: Trajectory2D) -> None:
    """Write the row-major 3×4 ``[R | t]`` of each pose (12 numbers a line), atomically."""
    c, s = np.cos(trajectory.poses[:, 2]), np.sin(trajectory.poses[:, 2])
    z, o = np.zeros(len(trajectory)), np.ones(len(trajectory))
    x, y = trajectory.poses[:, 0], trajectory.poses[:, 1]
    rows = np.column_stack([c, -s, z, x, s, c, z, y, z, z, o, z])
    with atomic_open(path) as handle:
        np.savetxt(handle, rows, fmt="%.9e")


def load_numeric_rows(path: Path, widths: tuple[int, ...], what: str) -> NDArray[np.float64]:
    """All numeric rows of a whitespace (or comma) separated file whose width is one of ``widths``;
    blank and ``#`` lines are skipped; every malformed line raises naming file and line (bytes
    that are not UTF-8 are replaced, so they fail the numeric parse of their line)."""
    if not path.is_file():
        raise InputFormatError(path, None, "file not found")
    rows: list[list[float]] = []
    width: int | None = None
    with open(path, encoding="utf-8", errors="replace", newline="\n") as handle:
        for lineno, line in enumerate(handle, start=1):
            text = line.strip()
            if not text or text.startswith("#"):
                continue
            try:
                values = [float(v) for v in text.replace(",", " ").split()]
            except ValueError as exc:
                raise InputFormatError(path, lineno, f"non-numeric value ({exc})") from None
            if width is None:
                if len(values) not in widths:
                    expected = " or ".join(str(w) for w in widths)
                    raise InputFormatError(
                        path, lineno, f"{len(values)} columns: expected {expected} ({what})"
                    )
                width = len(values)
            elif len(values) != width:
                raise InputFormatError(path, lineno, f"{len(values)} columns, expected {width}")
            if not np.all(np.isfinite(values)):
                raise InputFormatError(path, lineno, "NaN or infinite value")
            rows.append(values)
    if not rows:
        raise InputFormatError(path, None, f"no {what} in file")
    return np.asarray(rows, dtype=np.float64)


def read_trajectory(path: str | Path) -> Trajectory2D:
    """Read a TUM (8 columns) or KITTI (12, or 13 with a leading time) file as a planar trajectory.

    KITTI files without times get the line index as timestamp. The planar pose keeps x, y and the
    yaw
    of the rotation; for KITTI camera poses (y down) pass ground-plane coordinates instead.
    """
    path = Path(path)
    rows = load_numeric_rows(path, (8, 12, 13), "poses: 8 (TUM), 12 or 13 (KITTI)")
    if rows.shape[1] == 8:
        t, x, y = rows[:, 0], rows[:, 1], rows[:, 2]
        qx, qy, qz, qw = rows[:, 4], rows[:, 5], rows[:, 6], rows[:, 7]
        yaw = np.arctan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
        return Trajectory2D(t, np.column_stack([x, y, wrap_angle(yaw)]))
    if rows.shape[1] == 13:
        t, mats = rows[:, 0], rows[:, 1:]
    else:
        t, mats = np.arange(len(rows), dtype=float), rows
    yaw = np.arctan2(mats[:, 4], mats[:, 0])
    return Trajectory2D(t, np.column_stack([mats[:, 3], mats[:, 7], yaw]))
