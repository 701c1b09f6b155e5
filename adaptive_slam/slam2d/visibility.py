"""Free space seen by the keyframes of a local map: which points of a candidate alignment lie
where an earlier scan saw through.

The inlier ratio scores a candidate pose by the share of scan points near a map point. A robot
driving into a corridor sees new ground, and every new point counts against the true pose as
much as a point that contradicts the map; a pose a metre or two short of the truth keeps the
scan over mapped ground and can score higher. The contradiction is what matters: a point lying
closer to a keyframe's sensor than that keyframe's beam in the same direction ended is in space
the keyframe saw through. Points that land in space no keyframe observed are neither evidence
for nor against a pose.

Each keyframe keeps its scan as a range image (beam angle → range), so the test is one polar
conversion and one sorted lookup per keyframe, with no grid to build or re-build when a loop
closure moves the keyframes. Written here because neither Open3D nor the occupancy-grid
libraries answer "inside which scan's free space" for a few hundred points against moving scans.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from adaptive_slam.geometry import se2

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]


@dataclass(frozen=True)
class RangeView:
    """A scan as its sensor saw it: beam ``angles`` (sorted, rad) and ``ranges`` (m), each range
    the smallest of the beam and its two neighbours (a point next to a beam at a grazing wall is
    not taken as seen through), and ``angle_tolerance`` (rad): how far from the nearest beam a
    direction still counts as observed."""

    angles: FloatArray
    ranges: FloatArray
    angle_tolerance: float

    @classmethod
    def from_points(cls, points: FloatArray) -> RangeView:
        """The range image of a scan's filtered points (N, 2) in its own sensor frame."""
        pts = np.asarray(points, dtype=float)
        angles = np.arctan2(pts[:, 1], pts[:, 0])
        order = np.argsort(angles)
        angles = angles[order]
        ranges = np.hypot(pts[order, 0], pts[order, 1])
        if len(ranges) >= 3:
            ranges = np.minimum(ranges, np.minimum(np.roll(ranges, 1), np.roll(ranges, -1)))
        spacing = float(np.median(np.diff(angles))) if len(angles) >= 2 else 0.0
        return cls(angles, ranges, 1.5 * spacing)

    def seen_through(self, points: FloatArray, margin_m: float) -> BoolArray:
        """Which ``points`` (M, 2, in this view's sensor frame) lie more than ``margin_m`` short
        of the beam nearest their direction (within ``angle_tolerance``)."""
        if len(self.angles) < 2 or len(points) == 0:
            return np.zeros(len(points), dtype=bool)
        phi = np.arctan2(points[:, 1], points[:, 0])
        r = np.hypot(points[:, 0], points[:, 1])
        hi = np.clip(np.searchsorted(self.angles, phi), 1, len(self.angles) - 1)
        lo = hi - 1
        nearest = np.where(phi - self.angles[lo] <= self.angles[hi] - phi, lo, hi)
        observed = np.abs(self.angles[nearest] - phi) <= self.angle_tolerance
        return observed & (r < self.ranges[nearest] - margin_m)


def seen_through_any(
    points: FloatArray, views: list[tuple[FloatArray, RangeView]], margin_m: float
) -> BoolArray:
    """Which world ``points`` (M, 2) lie in the free space of any of ``views`` (world pose of the
    sensor, its range image)."""
    out = np.zeros(len(points), dtype=bool)
    for pose, view in views:
        out |= view.seen_through(se2.transform_points(se2.inverse(pose), points), margin_m)
    return out
