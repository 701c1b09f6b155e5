"""Loop closure of the 2D SLAM: candidates by pose proximity, each verified by a correlative search
on a submap of old keyframes, ICP, an inlier test and a plausibility gate on the correction."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from numpy.typing import NDArray

from adaptive_slam.geometry import se2
from adaptive_slam.icp2d.correlative import LikelihoodGrid, correlative_match
from adaptive_slam.icp2d.matchers import register
from adaptive_slam.icp2d.target import TargetCloud
from adaptive_slam.slam2d.config import Slam2DConfig
from adaptive_slam.slam2d.filters import voxel_downsample
from adaptive_slam.slam2d.keyframes import KeyframeMap, crop

FloatArray = NDArray[np.float64]


class LoopCloser:
    """Proposes and verifies loop closures between a new keyframe of ``kmap`` and older ones,
    adding the verified ones to its graph; counts attempts and rejections in ``counters``."""

    def __init__(self, config: Slam2DConfig, kmap: KeyframeMap, counters: dict[str, int]) -> None:
        self.config = config
        self.kmap = kmap
        self.counters = counters
        self.since_attempt = 0

    def candidates(
        self, pose: FloatArray, kf: int | None = None
    ) -> tuple[NDArray[np.int64], FloatArray]:
        """The keyframes a loop search from ``pose`` at keyframe id ``kf`` (default: the next new
        keyframe) would consider: at least ``min_separation_keyframes`` older and within
        ``search_radius_m``, nearest first (a search verifies the first ``max_candidates``).
        Returns their ids and distances in metres."""
        lc = self.config.loop_closure
        kf = len(self.kmap.keyframes) if kf is None else kf
        old = self.kmap.graph.poses[: max(kf - lc.min_separation_keyframes, 0)]
        dist = np.hypot(old[:, 0] - pose[0], old[:, 1] - pose[1])
        order = np.argsort(dist)
        order = order[dist[order] <= lc.search_radius_m]
        return order.astype(np.int64), dist[order]

    def try_close(self, kf: int, decision: bool | None = None) -> bool:
        """Search for a closure of keyframe ``kf`` (``decision``: the controller's, ``None``: the
        built-in schedule); returns whether one was added to the graph."""
        lc = self.config.loop_closure
        self.since_attempt += 1
        due = self.since_attempt >= lc.attempt_every if decision is None else decision
        if not due or kf <= lc.min_separation_keyframes:
            return False
        graph = self.kmap.graph
        ids, _ = self.candidates(graph.poses[kf], kf)
        candidates = [int(i) for i in ids[: lc.max_candidates]]
        if not candidates:
            return False
        self.since_attempt = 0
        points = self.kmap.keyframes[kf].points
        for cand in candidates:
            self.counters["n_loop_attempts"] += 1
            relative = self.verify(cand, kf, points)
            if relative is not None:
                graph.add_loop(cand, kf, relative)
                return True
        return False

    def verify(self, cand: int, kf: int, points: FloatArray) -> FloatArray | None:
        """The pose of keyframe ``kf`` in ``cand``'s frame if the loop is verified, else None."""
        lc, t = self.config.loop_closure, self.config.tracking
        poses = self.kmap.graph.poses
        keyframes = self.kmap.keyframes
        lo = max(0, cand - lc.submap_half_width)
        hi = min(kf - lc.min_separation_keyframes, cand + lc.submap_half_width + 1)
        parts = [
            se2.transform_points(se2.between(poses[cand], poses[j]), keyframes[j].points)
            for j in range(lo, hi)
        ]
        initial = se2.between(poses[cand], poses[kf])
        opts = replace(
            t.correlative, window_xy_m=lc.window_xy_m, window_theta_rad=lc.window_theta_rad
        )
        src = crop(points, np.zeros(3), opts.max_range_m)
        reach = float(np.sqrt((src**2).sum(axis=1).max())) if len(src) else 0.0
        submap = crop(
            voxel_downsample(np.vstack(parts), t.local_map_voxel_m),
            initial,
            reach + opts.window_xy_m,
        )
        if len(submap) < 10 or len(src) < 10:
            return None
        grid = LikelihoodGrid(submap, opts, opts.window_xy_m)
        coarse = correlative_match(src, grid, initial, opts, min_score=lc.min_correlative_score)
        if coarse.score < lc.min_correlative_score:
            return None
        if lc.ambiguity_ratio is not None:
            # a second distinct peak nearly as good (a corridor one bay on): the place is
            # ambiguous, and a closure there may be a bay off
            floor = lc.ambiguity_ratio * coarse.score
            rival = correlative_match(
                src, grid, initial, opts, min_score=floor, exclude=[coarse.transform]
            )
            if rival.score >= floor and rival.score > 0:
                self.counters["n_loop_ambiguous"] += 1
                return None
        target = TargetCloud(submap, t.icp.normal_neighbours)
        icp = register(points, target, coarse.transform, variant=t.variant, options=t.icp)
        if not icp.success:
            return None
        nearest = icp.final_nearest  # the last iteration's query, when it was at the transform
        if nearest is None:
            nearest = target.nearest(se2.transform_points(icp.transform, points))
        dist = nearest[0]
        if float(np.mean(dist <= t.inlier_distance_m)) < lc.min_inlier_ratio:
            return None
        # plausibility gate: the correction a loop implies must fit the drift that the path
        # between the two keyframes can have accumulated; in a Manhattan building a scan also
        # fits a corridor turned by 90°, and such a closure would fold the map
        correction = se2.between(initial, icp.transform)
        travel = self.travel(cand, kf)
        if abs(correction[2]) > lc.max_correction_rad + lc.correction_rad_per_m * travel:
            self.counters["n_loop_rejected"] += 1
            return None
        per_m = lc.correction_m_per_m
        if t.use_odometry and lc.odometry_correction_m_per_m is not None:
            per_m = lc.odometry_correction_m_per_m
        if np.hypot(correction[0], correction[1]) > lc.max_correction_m + per_m * travel:
            self.counters["n_loop_rejected"] += 1
            return None
        return icp.transform

    def travel(self, i: int, j: int) -> float:
        """Path length (m) between keyframes i < j along the current pose estimates."""
        poses = self.kmap.graph.poses[i : j + 1]
        return float(np.hypot(*np.diff(poses[:, :2], axis=0).T).sum())
