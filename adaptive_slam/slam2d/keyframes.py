"""The keyframes of the 2D SLAM: their points and pose-graph nodes, every scan's place relative to
a keyframe, the local map that scan-to-map tracking aligns to, and the global map."""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
from numpy.typing import NDArray

from adaptive_slam.datasets.scan import LaserScan
from adaptive_slam.geometry import se2
from adaptive_slam.geometry.trajectory import Trajectory2D
from adaptive_slam.icp2d.target import TargetCloud
from adaptive_slam.slam2d.config import Slam2DConfig
from adaptive_slam.slam2d.filters import (
    RedundancyFilteredMap,
    radius_outlier_filter,
    voxel_downsample,
)
from adaptive_slam.slam2d.pose_graph import PoseGraph2D
from adaptive_slam.slam2d.visibility import RangeView

FloatArray = NDArray[np.float64]


@dataclass
class Keyframe:
    """A scan kept for the map: its filtered points (K, 2) in its own sensor frame, its wheel
    odometry reading (``None`` without), and (made on first use, by the free-space test only)
    their range image ``view``."""

    points: FloatArray
    scan_index: int
    timestamp: float
    odometry: FloatArray | None = None

    @cached_property
    def view(self) -> RangeView:
        return RangeView.from_points(self.points)


def crop(points: FloatArray, centre: FloatArray, radius: float) -> FloatArray:
    """The points within ``radius`` of ``centre``'s position."""
    return points[np.sum((points - centre[:2]) ** 2, axis=1) <= radius * radius]


class KeyframeMap:
    """Keyframes and their nodes in ``graph``, the per-scan track, the local map and the global
    map. ``version`` counts the changes of keyframe poses (the global map is cached on it)."""

    def __init__(self, config: Slam2DConfig, graph: PoseGraph2D) -> None:
        self.config = config
        self.graph = graph
        self.keyframes: list[Keyframe] = []
        # per processed scan: (timestamp, keyframe id, pose in that keyframe's frame)
        self.track: list[tuple[float, int, FloatArray]] = []
        self.local: TargetCloud | None = None
        # the local map's keyframes as (pose, range image), with free_space_weight only
        self.local_views: list[tuple[FloatArray, RangeView]] = []
        self.version = 0
        self._map_cache: tuple[int, FloatArray] | None = None

    def is_keyframe(self, pose: FloatArray) -> bool:
        """The built-in rule: ``pose`` is far enough (distance or angle) from the last keyframe."""
        t = self.config.tracking
        rel = se2.between(self.graph.poses[-1], pose)
        return bool(
            np.hypot(rel[0], rel[1]) >= t.keyframe_distance_m or abs(rel[2]) >= t.keyframe_angle_rad
        )

    def add(
        self,
        points: FloatArray,
        scan: LaserScan,
        pose: FloatArray,
        odometry: FloatArray | None,
        shape: FloatArray | None,
    ) -> int:
        """A new keyframe at ``pose`` and its graph node (``odometry`` from the last one, with the
        translation information ``shape``); returns its id."""
        odom = None if scan.odometry is None else np.asarray(scan.odometry, dtype=float).copy()
        self.keyframes.append(Keyframe(points, scan.index, scan.timestamp, odom))
        kf = self.graph.add_node(pose, odometry, shape)
        self.track.append((scan.timestamp, kf, np.zeros(3)))
        return kf

    def add_scan(self, timestamp: float, pose: FloatArray) -> None:
        """A scan that is no keyframe, kept relative to the last keyframe."""
        kf = len(self.keyframes) - 1
        self.track.append((timestamp, kf, se2.between(self.graph.poses[kf], pose)))

    def rebuild_local(self) -> None:
        self.local, self.local_views = self.build_local()

    def build_local(
        self, moved: dict[int, FloatArray] | None = None
    ) -> tuple[TargetCloud, list[tuple[FloatArray, RangeView]]]:
        """The local map at the current keyframe poses (``moved``: other poses for some), and its
        keyframes' sensor poses and range images."""
        t = self.config.tracking
        first = max(0, len(self.keyframes) - t.local_map_keyframes)
        poses = self.graph.poses
        moved = moved or {}
        ids = set(range(first, len(self.keyframes)))
        ids.update(self.loop_submap_ids(first))
        at = {i: moved.get(i, poses[i]) for i in sorted(ids)}
        parts = [se2.transform_points(p, self.keyframes[i].points) for i, p in at.items()]
        pts = voxel_downsample(np.vstack(parts), t.local_map_voxel_m)
        # the range images only where the free-space test will read them
        views = [(p, self.keyframes[i].view) for i, p in at.items()] if t.free_space_weight else []
        return TargetCloud(pts, t.icp.normal_neighbours), views

    def loop_submap_ids(self, first: int) -> list[int]:
        """Old keyframes that loop closures tie to the local window (keyframes ``first`` on):
        the verification submap (the candidate and its ``submap_half_width`` neighbours) of every
        closure whose new keyframe is still in the window. The graph has just made them consistent
        with the current keyframes, and a revisit sees what they mapped; tracking against the
        recent keyframes alone can find two near-equal fits in a symmetric place."""
        lc = self.config.loop_closure
        if not lc.track_loop_submaps:
            return []
        out: list[int] = []
        for i, j, _ in self.graph.loops:
            if j >= first:
                lo = max(0, i - lc.submap_half_width)
                out.extend(range(lo, min(first, i + lc.submap_half_width + 1)))
        return out

    def trajectory(self) -> Trajectory2D:
        """Poses of every processed scan at the current (loop-closed) keyframe estimates."""
        if not self.track:
            return Trajectory2D(np.zeros(0), np.zeros((0, 3)))
        kf_poses = self.graph.poses
        times = np.array([t for t, _, _ in self.track])
        ids = np.array([k for _, k, _ in self.track])
        rel = np.array([r for _, _, r in self.track])
        return Trajectory2D(times, se2.compose_many(kf_poses[ids], rel))

    def global_map(self) -> FloatArray:
        """Map points (N, 2): keyframes at their current poses, inserted in order through the
        redundancy filter, then the radius outlier filter. Cached until a pose changes."""
        if self._map_cache is not None and self._map_cache[0] == self.version:
            return self._map_cache[1]
        mf = self.config.map_filter
        gmap = RedundancyFilteredMap(mf.d_min_m)
        for kf, p in zip(self.keyframes, self.graph.poses, strict=True):
            gmap.insert(se2.transform_points(p, kf.points))
        pts = radius_outlier_filter(gmap.points, mf.outlier_radius_m, mf.outlier_min_neighbours)
        self._map_cache = (self.version, pts)
        return pts

    def local_map(self) -> FloatArray:
        """The current local map points (N, 2)."""
        return np.zeros((0, 2)) if self.local is None else self.local.points
