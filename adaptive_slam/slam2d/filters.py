"""Scan preprocessing and the AGV paper's map filters (Sec. 3.2).

- Raw scans: beams with NaN/inf range, a range outside [min_range_m, max_range_m) (a reading at the
  sensor's maximum is "no return"), or a quality below ``min_quality`` are dropped.
- Redundancy filter: a new map point closer than ``D_min`` (the paper: 0.10 m) to any map point, or
to
  a point inserted before it, is dropped. The paper checks all pairs; here a KD-tree answers it.
- Radius outlier filter: a map point with fewer than ``N_min`` neighbours within ``R`` is removed.
  The paper gives R = 14 without a unit; we use metres throughout and a default of 0.25 m (see
  :class:`MapFilterConfig`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from adaptive_slam.config_build import NON_NEGATIVE, POSITIVE, at_least, domains
from adaptive_slam.datasets.scan import LaserScan

FloatArray = NDArray[np.float64]


@domains(
    min_range_m=NON_NEGATIVE, max_range_m=POSITIVE, min_quality=NON_NEGATIVE, min_points=at_least(1)
)
@dataclass(frozen=True)
class ScanFilterConfig:
    """Raw-scan filter: ranges in metres; ``max_range_m=None`` uses the scan's sensor limit."""

    min_range_m: float = 0.1
    max_range_m: float | None = None
    min_quality: float = 0.0
    min_points: int = 10

    def __post_init__(self) -> None:
        if self.max_range_m is not None and self.max_range_m <= self.min_range_m:
            raise ValueError(  # build_dataclass names the key's prefix
                f"max_range_m={self.max_range_m:g} must exceed "
                f"min_range_m={self.min_range_m:g}: every beam would be dropped"
            )


@dataclass(frozen=True)
class ScanFilterStats:
    """Beams kept and dropped by each rule for one scan."""

    n_beams: int
    n_kept: int
    n_nonfinite: int
    n_out_of_range: int
    n_low_quality: int


def scan_to_points(scan: LaserScan, config: ScanFilterConfig) -> tuple[FloatArray, ScanFilterStats]:
    """Filtered beams of ``scan`` as points (K, 2) in the sensor frame, and what was dropped."""
    ranges = scan.ranges
    finite = np.isfinite(ranges) & np.isfinite(scan.angles)
    max_r = scan.max_range_m if config.max_range_m is None else config.max_range_m
    max_r = min(max_r, scan.max_range_m)
    with np.errstate(invalid="ignore"):
        in_range = finite & (ranges >= config.min_range_m) & (ranges < max_r)
    keep = in_range.copy()
    n_low_quality = 0
    if scan.quality is not None and config.min_quality > 0:
        good = scan.quality >= config.min_quality
        n_low_quality = int((keep & ~good).sum())
        keep &= good
    r, a = ranges[keep], scan.angles[keep]
    stats = ScanFilterStats(
        n_beams=len(ranges),
        n_kept=int(keep.sum()),
        n_nonfinite=int((~finite).sum()),
        n_out_of_range=int((finite & ~in_range).sum()),
        n_low_quality=n_low_quality,
    )
    return np.column_stack([r * np.cos(a), r * np.sin(a)]), stats


@domains(d_min_m=NON_NEGATIVE, outlier_radius_m=POSITIVE, outlier_min_neighbours=NON_NEGATIVE)
@dataclass(frozen=True)
class MapFilterConfig:
    """The paper's map filters. ``d_min_m``: redundancy distance (paper: 10 cm).
    ``outlier_radius_m`` and ``outlier_min_neighbours``: radius outlier filter (paper: R = 14,
    unit not stated, and
    N_min = 1). Read as 14 cm, R would remove correct wall points, because the redundancy filter
    leaves neighbouring map points 10–20 cm apart; 0.25 m keeps walls and still removes isolated
    returns (e.g. reflections off glass). Set ``outlier_min_neighbours=0`` to switch it off."""

    d_min_m: float = 0.10
    outlier_radius_m: float = 0.25
    outlier_min_neighbours: int = 1


def thin_points(points: FloatArray, d_min_m: float) -> FloatArray:
    """Greedy redundancy filter within one set: keep a point unless an earlier kept point lies
    closer than ``d_min_m``. Points are processed in their given order."""
    if len(points) < 2 or d_min_m <= 0:
        return points
    pairs = cKDTree(points).query_pairs(d_min_m, output_type="ndarray")
    if len(pairs) == 0:
        return points
    pairs = pairs[np.lexsort((pairs[:, 0], pairs[:, 1]))]  # by later point, then earlier
    dropped = np.zeros(len(points), dtype=bool)
    for i, j in pairs:  # i < j: j is dropped if a kept earlier point is too close
        if not dropped[i]:
            dropped[j] = True
    return points[~dropped]


class RedundancyFilteredMap:
    """A growing global point map (metres, world frame) with the paper's redundancy filter.

    New points are checked against a KD-tree of the settled map and a small KD-tree of recent
    insertions; the recent buffer is merged into the settled tree when it grows, so an insertion
    costs O(k log n) instead of the paper's all-pairs loop.
    """

    def __init__(self, d_min_m: float, merge_every: int = 4096) -> None:
        self.d_min_m = d_min_m
        self.merge_every = merge_every
        self._settled = np.zeros((0, 2))
        self._settled_tree: cKDTree | None = None
        self._recent: list[FloatArray] = []
        self._n_recent = 0

    def __len__(self) -> int:
        return len(self._settled) + self._n_recent

    @property
    def points(self) -> FloatArray:
        """All map points (N, 2) in insertion order."""
        if not self._recent:
            return self._settled
        return np.vstack([self._settled, *self._recent])

    def insert(self, points: FloatArray) -> int:
        """Insert world-frame points (K, 2); returns how many passed the redundancy filter."""
        pts = thin_points(np.asarray(points, dtype=float).reshape(-1, 2), self.d_min_m)
        keep = np.ones(len(pts), dtype=bool)
        if self._settled_tree is not None and len(pts):
            dist, _ = self._settled_tree.query(pts, k=1, distance_upper_bound=self.d_min_m)
            keep &= dist >= self.d_min_m
        if self._recent and keep.any():
            recent = np.vstack(self._recent)
            dist, _ = cKDTree(recent).query(pts[keep], k=1, distance_upper_bound=self.d_min_m)
            idx = np.flatnonzero(keep)
            keep[idx[dist < self.d_min_m]] = False
        new = pts[keep]
        if len(new):
            self._recent.append(new)
            self._n_recent += len(new)
        if self._n_recent >= self.merge_every:
            self._settled = self.points
            self._settled_tree = cKDTree(self._settled)
            self._recent, self._n_recent = [], 0
        return len(new)


def radius_outlier_filter(points: FloatArray, radius_m: float, min_neighbours: int) -> FloatArray:
    """Remove points with fewer than ``min_neighbours`` other points within ``radius_m``."""
    if min_neighbours <= 0 or len(points) == 0:
        return points
    counts = cKDTree(points).query_ball_point(points, r=radius_m, return_length=True)
    return points[np.asarray(counts) - 1 >= min_neighbours]


def voxel_downsample(points: FloatArray, voxel_m: float) -> FloatArray:
    """Keep the first point of each ``voxel_m`` square cell (order preserved)."""
    if len(points) == 0 or voxel_m <= 0:
        return points
    keys = np.floor(points / voxel_m).astype(np.int64)
    keys -= keys.min(axis=0)
    # one int64 key per cell: np.unique on rows (axis=0) sorts a structured view, several times
    # slower; the first occurrence of each key is the same either way (a stable sort)
    flat = keys[:, 0] * (int(keys[:, 1].max()) + 1) + keys[:, 1]
    _, first = np.unique(flat, return_index=True)
    return points[np.sort(first)]
