"""The prior map of a track: a voxel-downsampled point cloud in the world frame, cropped around
the vehicle for the online submap, cached on disk.

Race stacks localize against a map surveyed beforehand; pure odometry drifts metres per lap. The
map here comes from a survey drive with ground-truth poses (ray-cast scans along the centre line,
accumulated and voxel-downsampled). Points are stored sorted by square tiles so that a crop is a
concatenation of a few contiguous slices plus one exact distance test.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import os
import zipfile
import zlib
from collections.abc import Iterable
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import small_gicp
from numpy.typing import NDArray

from adaptive_slam.atomic import atomic_path
from adaptive_slam.errors import InputFormatError

if TYPE_CHECKING:
    from adaptive_slam.lidar.registration import FlatnessCache

log = logging.getLogger(__name__)
FloatArray = NDArray[np.float64]

#: What reading a damaged ``.npz`` raises (a truncated zip, a bad member, a missing array).
_LOAD_ERRORS = (OSError, EOFError, KeyError, ValueError, TypeError, zipfile.BadZipFile, zlib.error)


class PriorMap:
    """Map points (M, 3) float64 in the world frame with a tile index for radius crops.

    ``voxel_m`` is the resolution the map was downsampled to; ``tile_m`` the tile edge of the
    crop index (metres)."""

    def __init__(self, points: FloatArray, voxel_m: float, tile_m: float = 32.0) -> None:
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        keys = np.floor(pts[:, :2] / tile_m).astype(np.int64)
        order = np.lexsort((keys[:, 1], keys[:, 0]))
        self.points = np.ascontiguousarray(pts[order])
        self.voxel_m = float(voxel_m)
        self.tile_m = float(tile_m)
        keys = keys[order]
        change = np.r_[True, np.any(keys[1:] != keys[:-1], axis=1)]
        starts = np.flatnonzero(change)
        ends = np.r_[starts[1:], len(keys)]
        self._flatness: FlatnessCache | None = None
        self._tiles = {
            (int(keys[s, 0]), int(keys[s, 1])): (int(s), int(e))
            for s, e in zip(starts, ends, strict=True)
        }

    def __len__(self) -> int:
        return len(self.points)

    @property
    def flatness(self) -> FlatnessCache:
        """The per-point neighbourhood flatness of the map (computed lazily, kept)."""
        if self._flatness is None:
            from adaptive_slam.lidar.registration import FlatnessCache

            self._flatness = FlatnessCache(self.points)
        return self._flatness

    def crop(self, centre_xy: FloatArray, radius_m: float) -> FloatArray:
        """Map points within ``radius_m`` (horizontal distance) of ``centre_xy``."""
        return self.points[self.crop_index(centre_xy, radius_m)]

    def crop_index(self, centre_xy: FloatArray, radius_m: float) -> NDArray[np.int64]:
        """Indices (into ``points``, ascending) of the points within ``radius_m`` (horizontal
        distance) of ``centre_xy``."""
        cx, cy = float(centre_xy[0]), float(centre_xy[1])
        t = self.tile_m
        x0, x1 = int(np.floor((cx - radius_m) / t)), int(np.floor((cx + radius_m) / t))
        y0, y1 = int(np.floor((cy - radius_m) / t)), int(np.floor((cy + radius_m) / t))
        slices = [
            self._tiles[(i, j)]
            for i in range(x0, x1 + 1)
            for j in range(y0, y1 + 1)
            if (i, j) in self._tiles
        ]
        if not slices:
            return np.zeros(0, np.int64)
        idx = np.concatenate([np.arange(s, e, dtype=np.int64) for s, e in slices])
        pts = self.points[idx]
        d2 = (pts[:, 0] - cx) ** 2 + (pts[:, 1] - cy) ** 2
        return idx[d2 <= radius_m * radius_m]

    def save(self, path: Path, meta: dict[str, object]) -> None:
        """Write the map (float32 points) and its metadata atomically to an ``.npz`` file."""
        with atomic_path(path) as tmp:
            with open(tmp, "wb") as fh:
                np.savez_compressed(
                    fh,
                    points=self.points.astype(np.float32),
                    voxel_m=self.voxel_m,
                    meta=json.dumps(meta),
                )

    @classmethod
    def load(cls, path: Path) -> PriorMap:
        """Read a map written by :meth:`save`; a damaged file (truncated, not an ``.npz``,
        missing arrays, points not (M, 3) finite, a voxel size not positive) raises
        :class:`InputFormatError`."""
        try:
            with np.load(path, allow_pickle=False) as data:
                points = np.asarray(data["points"], dtype=np.float64)
                voxel_m = float(data["voxel_m"])
        except _LOAD_ERRORS as exc:
            raise InputFormatError(path, None, f"not a prior map file: {exc}") from None
        if points.ndim != 2 or points.shape[1] != 3 or not np.isfinite(points).all():
            raise InputFormatError(
                path, None, f"points of shape {points.shape} are not (M, 3) finite"
            )
        if not (math.isfinite(voxel_m) and voxel_m > 0):
            raise InputFormatError(path, None, f"voxel_m={voxel_m} is not positive")
        return cls(points, voxel_m)


def accumulate(scans_world: Iterable[FloatArray], voxel_m: float, chunk: int = 50) -> FloatArray:
    """Voxel-downsample a stream of world-frame point arrays into one cloud (small_gicp voxel
    grid, single-threaded so the result is deterministic); downsampled every ``chunk`` scans to
    bound memory."""
    merged = np.zeros((0, 3))
    pending: list[FloatArray] = []

    def flush() -> FloatArray:
        pts = np.concatenate([merged, *pending]) if pending else merged
        pending.clear()
        if len(pts) == 0:
            return pts
        ds = small_gicp.voxelgrid_sampling(np.ascontiguousarray(pts), voxel_m, num_threads=1)
        return np.asarray(ds.points())[:, :3].copy()

    for i, pts in enumerate(scans_world):
        pending.append(np.asarray(pts, dtype=np.float64).reshape(-1, 3))
        if (i + 1) % chunk == 0:
            merged = flush()
    return flush()


def cache_dir() -> Path:
    """Where prior maps are cached: ``$ADAPTIVE_SLAM_CACHE`` or ``~/.cache/adaptive-slam``."""
    root = os.environ.get("ADAPTIVE_SLAM_CACHE")
    return Path(root) if root else Path.home() / ".cache" / "adaptive-slam"


def cache_key(payload: dict[str, object]) -> str:
    """A stable short hash of a JSON-serialisable description of how a map was made."""
    blob = json.dumps(payload, sort_keys=True, default=str).encode()
    return hashlib.sha256(blob).hexdigest()[:16]
