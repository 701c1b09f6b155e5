"""A folder of ``.pcd`` / ``.ply`` LiDAR sweeps read as a sequence of ``PointCloudScan``.

Files are read with Open3D's tensor reader (``open3d.t.io.read_point_cloud``), which keeps an
``intensity`` field when the file has one. They are ordered by name, numeric stems numerically
(``9.pcd`` before ``10.pcd``) and before any non-numeric ones. Optional ``times.txt`` (one time a
line) and ``poses.txt`` (KITTI 3×4 rows, 12 or 13 columns, in the sensor frame) beside the files
give stamps and ground truth; without ``times.txt`` a numeric stem is the stamp (times
``stem_scale_s``: 1 for names in seconds, 1e-9 for nanoseconds), else ``index / rate_hz``. PCD and
PLY files keep no per-point times, rings or columns, so those fields are ``None``.
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from adaptive_slam.datasets.pointcloud import PointCloudScan
from adaptive_slam.errors import InputFormatError
from adaptive_slam.geometry.trajectory3d import read_kitti_poses, read_times

FloatArray = NDArray[np.float64]

SUFFIXES = (".pcd", ".ply")
_NUMERIC = re.compile(r"^[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?$")
#: Point-field names taken as intensity, in order of preference.
_INTENSITY_FIELDS = ("intensity", "intensities", "scalar_intensity")


def _numeric_stem(path: Path) -> float | None:
    return float(path.stem) if _NUMERIC.match(path.stem) else None


def _sort_key(path: Path) -> tuple[int, float, str]:
    value = _numeric_stem(path)
    return (0, value, path.name) if value is not None else (1, 0.0, path.name)


def _declared_points(path: Path) -> int:
    """Point count a PCD (``POINTS``) or PLY (``element vertex``) header declares.

    Raises ``InputFormatError`` naming the file when the header cannot be parsed.
    """
    try:
        with open(path, "rb") as handle:
            head = handle.read(4096)
    except OSError as exc:
        raise InputFormatError(path, None, f"cannot open ({exc})") from None
    lines = head.split(b"\n")
    suffix = path.suffix.lower()
    for lineno, raw in enumerate(lines, start=1):
        text = raw.decode("ascii", errors="replace").strip()
        words = text.split()
        if suffix == ".pcd" and words[:1] == ["POINTS"] and len(words) == 2:
            try:
                return int(words[1])
            except ValueError:
                raise InputFormatError(path, lineno, f"bad POINTS line {text!r}") from None
        if suffix == ".ply" and words[:2] == ["element", "vertex"] and len(words) == 3:
            try:
                return int(words[2])
            except ValueError:
                raise InputFormatError(path, lineno, f"bad vertex count {text!r}") from None
        if words[:1] in (["DATA"], ["end_header"]):
            break
    kind = "PCD header without POINTS" if suffix == ".pcd" else "PLY header without vertices"
    raise InputFormatError(path, None, f"not a readable point cloud ({kind})")


def read_point_cloud_file(path: str | Path) -> tuple[FloatArray, NDArray[np.float32] | None]:
    """Points (N, 3) float64 and intensities (N,) float32 (``None`` if absent) of a PCD/PLY file.

    Non-finite points are kept (the folder reader removes and counts them). A file Open3D cannot
    read completely (bad header, truncated data) raises ``InputFormatError`` naming it.
    """
    import open3d as o3d

    path = Path(path)
    if not path.is_file():
        raise InputFormatError(path, None, "file not found")
    declared = _declared_points(path)
    if declared == 0:
        return np.zeros((0, 3)), None
    # Open3D reports failures as warnings and returns an empty (or partial) cloud: silence the
    # warning and compare with the header's count instead
    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
        try:
            cloud = o3d.t.io.read_point_cloud(path)
        except (RuntimeError, ValueError) as exc:  # Open3D refuses a header (a field size of
            # 0) or cannot decode it (a header that is not UTF-8)
            text = re.sub(r"\x1b\[[0-9;]*m", "", str(exc))  # no colour codes
            reason = " ".join(text.split(": ", 1)[-1].split())  # no source location
            raise InputFormatError(path, None, f"Open3D cannot read it: {reason}") from None
    fields = cloud.point
    n_read = len(fields.positions) if "positions" in fields else 0
    if n_read != declared:
        raise InputFormatError(
            path, None, f"Open3D read {n_read} of the {declared} points the header declares"
        )
    points = fields.positions.numpy().astype(np.float64).reshape(-1, 3)
    intensity = None
    for name in _INTENSITY_FIELDS:
        if name in fields:
            intensity = np.ascontiguousarray(fields[name].numpy().reshape(-1), dtype=np.float32)
            break
    return points, intensity


class PointCloudFolder:
    """A sequence of ``PointCloudScan`` from a folder of ``.pcd`` / ``.ply`` files (module doc).

    ``pattern`` is a glob (default every ``.pcd`` and ``.ply``, any case). ``times`` (N,) seconds
    and ``poses`` (N, 4, 4) or ``None`` come from ``times.txt`` / ``poses.txt`` when present
    (count mismatches raise ``InputFormatError`` naming both); scans are read lazily, with NaN and
    infinite points removed and counted in ``n_nonfinite`` (cumulative over all reads).
    """

    def __init__(
        self,
        folder: str | Path,
        pattern: str | None = None,
        *,
        rate_hz: float = 10.0,
        stem_scale_s: float = 1.0,
    ) -> None:
        self.folder = Path(folder)
        if not self.folder.is_dir():
            raise InputFormatError(self.folder, None, "not a folder")
        if pattern is None:
            candidates = [p for p in self.folder.iterdir() if p.suffix.lower() in SUFFIXES]
        else:
            candidates = list(self.folder.glob(pattern))
        self.files = sorted((p for p in candidates if p.is_file()), key=_sort_key)
        n = len(self.files)
        self.n_nonfinite = 0

        times_path = self.folder / "times.txt"
        if times_path.is_file():
            self.times = read_times(times_path)
            if len(self.times) != n:
                raise InputFormatError(
                    times_path, None, f"{len(self.times)} times but {n} point clouds in the folder"
                )
        else:
            stems = [_numeric_stem(p) for p in self.files]
            if n and all(v is not None for v in stems):
                self.times = np.array(stems, dtype=np.float64) * stem_scale_s
            else:
                self.times = np.arange(n, dtype=np.float64) / rate_hz

        self.poses: FloatArray | None = None
        poses_path = self.folder / "poses.txt"
        if poses_path.is_file():
            poses = read_kitti_poses(poses_path).poses
            if len(poses) != n:
                raise InputFormatError(
                    poses_path, None, f"{len(poses)} poses but {n} point clouds in {self.folder}"
                )
            self.poses = poses

    def __len__(self) -> int:
        return len(self.files)

    def __getitem__(self, index: int) -> PointCloudScan:
        """Scan ``index`` (negative counts from the end), non-finite points removed."""
        if not -len(self) <= index < len(self):
            raise IndexError(f"scan {index} out of range for {len(self)} scans")
        i = index % len(self)
        points, intensity = read_point_cloud_file(self.files[i])
        finite = np.all(np.isfinite(points), axis=1)
        if not finite.all():
            self.n_nonfinite += int((~finite).sum())
            points = points[finite]
            intensity = None if intensity is None else intensity[finite]
        return PointCloudScan(points, stamp=float(self.times[i]), index=i, intensity=intensity)

    def __iter__(self) -> Iterator[PointCloudScan]:
        for i in range(len(self)):
            yield self[i]
