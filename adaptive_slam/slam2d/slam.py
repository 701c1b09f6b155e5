"""Incremental 2D ICP SLAM (the AGV paper's Sec. 3.2–3.3, plus scan-to-map tracking and loop
closure).

Per scan: filter the raw beams, predict the pose (constant velocity, or the log's odometry), align
the scan with one of the paper's ICP variants — to the previous scan (``scan2scan``, the paper's
mode) or to a local map of recent keyframes (``scan2map``) — and fall back to a correlative search
when the local match is poor. Keyframes enter a GTSAM pose graph; loop closures are proposed by pose
proximity and accepted only after correlative + ICP verification. The global map is the keyframes'
points at their current (loop-closed) poses, through the paper's redundancy and outlier filters.

:class:`Slam2D` composes three parts: the :class:`~adaptive_slam.slam2d.tracking.Tracker` (tracking
hypotheses and their state), the :class:`~adaptive_slam.slam2d.keyframes.KeyframeMap` (keyframes,
their graph nodes, the local and global map) and the
:class:`~adaptive_slam.slam2d.loop_closure.LoopCloser`.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from adaptive_slam.datasets.scan import LaserScan
from adaptive_slam.errors import AdaptiveSlamError
from adaptive_slam.geometry import se2
from adaptive_slam.geometry.trajectory import Trajectory2D
from adaptive_slam.icp2d.target import TargetCloud
from adaptive_slam.pipeline import ParamSpec, StepResult, clamp_params
from adaptive_slam.slam2d.config import Slam2DConfig
from adaptive_slam.slam2d.filters import scan_to_points
from adaptive_slam.slam2d.keyframes import Keyframe, KeyframeMap
from adaptive_slam.slam2d.loop_closure import LoopCloser
from adaptive_slam.slam2d.pose_graph import PoseGraph2D
from adaptive_slam.slam2d.tracking import Tracker, translation_shape

FloatArray = NDArray[np.float64]
#: ``Slam2D``'s keyframe hook: (keyframe id, filtered points, tracked pose) -> None.
Anchor = Callable[[int, FloatArray, FloatArray], None]

__all__ = ["PARAM_SPACE", "Keyframe", "Slam2D", "TrackedScan"]

PARAM_SPACE: tuple[ParamSpec, ...] = (
    ParamSpec("max_correspondence_distance_m", 0.1, 2.0, 0.05),
    ParamSpec("max_iterations", 1, 100, 1, integer=True),
    ParamSpec("keyframe_distance_m", 0.0, 2.0, 0.05),
    ParamSpec("local_map_keyframes", 1, 60, 1, integer=True),
    ParamSpec("min_inlier_ratio", 0.1, 0.95, 0.05),
)


@dataclass
class TrackedScan:
    """A scan aligned by :meth:`Slam2D.track` but not yet committed to the map: what a controller
    sees before deciding whether it becomes a keyframe and whether a loop search runs.

    ``pose`` [x, y, θ] is the registered world pose, ``motion`` the pose relative to the last
    keyframe (what the keyframe rule thresholds), ``keyframe_rule`` the built-in rule's decision and
    ``match`` the registration's stats (``inlier_ratio``, ``final_error_m``, ...; empty for the
    first scan, which is always a keyframe). ``skipped`` scans (too few valid beams) keep the last
    pose and are not mapped.
    """

    scan: LaserScan
    points: FloatArray
    pose: FloatArray
    motion: FloatArray
    keyframe_rule: bool
    stats: dict[str, Any]
    match: dict[str, Any]
    elapsed_ms: float
    first: bool = False
    skipped: bool = False


class Slam2D:
    """The 2D ICP SLAM; implements the pipeline protocol (``step``, ``params``, ``set_params``,
    ``param_space``). Poses are [x, y, θ] in the frame of the first scan."""

    #: sizes of the constrainability score [θ, x, y] and of the SE(2) pose [x, y, θ]
    score_dim = 3
    pose_dim = 3

    def __init__(
        self,
        config: Slam2DConfig | None = None,
        origin: FloatArray | None = None,
        origin_sigmas: FloatArray | None = None,
        anchor: Anchor | None = None,
    ) -> None:
        """``origin``: the first scan's pose (default zero: the SLAM's frame is the first
        scan's), held by a prior with ``origin_sigmas`` (default: pinned). ``anchor``, when
        given, is called with each new keyframe's id, filtered points and tracked pose before
        the graph is optimised, and may add absolute constraints (``graph.add_prior``): how
        localization on a saved map ties this SLAM to the map's frame."""
        config = config or Slam2DConfig()
        self.origin = np.zeros(3) if origin is None else np.asarray(origin, dtype=float).copy()
        self.anchor = anchor
        self.graph = PoseGraph2D(config.pose_graph, first_prior_sigmas=origin_sigmas)
        self.counters = {
            "n_scans": 0,
            "n_skipped_scans": 0,
            "n_invalid_beams": 0,
            "n_out_of_range_beams": 0,
            "n_low_quality_beams": 0,
            "n_fallbacks": 0,
            "n_fallbacks_used": 0,
            "n_poor_matches": 0,
            "n_slides": 0,
            "n_degenerate": 0,
            "n_loop_attempts": 0,
            "n_loop_closures": 0,
            "n_loop_rejected": 0,
            "n_loop_pruned": 0,
            "n_loop_ambiguous": 0,
            "n_revision_checks": 0,
            "n_revisions": 0,
            "n_wheel_edges": 0,
            "n_wheel_slips": 0,
        }
        self.map = KeyframeMap(config, self.graph)
        self.tracker = Tracker(config, self.map, self.counters)
        self.tracker.last_pose = self.origin.copy()
        self.loops = LoopCloser(config, self.map, self.counters)
        self._config = config
        self._pending: TrackedScan | None = None

    @property
    def config(self) -> Slam2DConfig:
        """The configuration; setting it reaches the tracker, the keyframe map and the loop
        closer."""
        return self._config

    @config.setter
    def config(self, config: Slam2DConfig) -> None:
        self._config = config
        self.map.config = self.tracker.config = self.loops.config = config

    @property
    def keyframes(self) -> list[Keyframe]:
        """The keyframes, oldest first (keyframe id = index = pose-graph node)."""
        return self.map.keyframes

    # --- pipeline protocol -------------------------------------------------------------------
    @property
    def param_space(self) -> tuple[ParamSpec, ...]:
        """Names, safe ranges and step sizes of the tunable parameters."""
        return PARAM_SPACE

    @property
    def params(self) -> dict[str, float]:
        """Current values of the tunable parameters."""
        t = self.config.tracking
        return {
            "max_correspondence_distance_m": float(t.icp.max_correspondence_distance_m or 0.0),
            "max_iterations": float(t.icp.max_iterations),
            "keyframe_distance_m": t.keyframe_distance_m,
            "local_map_keyframes": float(t.local_map_keyframes),
            "min_inlier_ratio": t.good_match_ratio,
        }

    def set_params(self, **values: float) -> dict[str, float]:
        """Set parameters (clamped to :data:`PARAM_SPACE`); returns the values applied."""
        applied, _ = clamp_params(PARAM_SPACE, values)
        t = self.config.tracking
        icp = t.icp
        if "max_correspondence_distance_m" in applied:
            icp = replace(
                icp, max_correspondence_distance_m=applied["max_correspondence_distance_m"]
            )
        if "max_iterations" in applied:
            icp = replace(icp, max_iterations=int(applied["max_iterations"]))
        t = replace(
            t,
            icp=icp,
            keyframe_distance_m=applied.get("keyframe_distance_m", t.keyframe_distance_m),
            local_map_keyframes=int(applied.get("local_map_keyframes", t.local_map_keyframes)),
            min_inlier_ratio=applied.get("min_inlier_ratio", t.min_inlier_ratio),
        )
        self.config = replace(self.config, tracking=t)
        if "local_map_keyframes" in applied and self.keyframes:
            self.map.rebuild_local()
        return applied

    def step(
        self, scan: LaserScan, keyframe: bool | None = None, loop: bool | None = None
    ) -> StepResult:
        """Process one scan (:meth:`track`, then :meth:`commit` with the given decisions; ``None``
        keeps the built-in rules); returns its pose estimate and a stats record."""
        return self.commit(self.track(scan), keyframe=keyframe, loop=loop)

    def track(self, scan: LaserScan) -> TrackedScan:
        """Filter, predict and align one scan — its pose is known afterwards — without touching
        the map; every call must be followed by :meth:`commit` of the returned scan, which decides
        whether it becomes a keyframe. Raises :class:`AdaptiveSlamError` while a scan is pending."""
        if self._pending is not None:
            raise AdaptiveSlamError(
                f"scan {self._pending.scan.index} is tracked but not committed; commit() it first"
            )
        start = time.perf_counter()
        tracker = self.tracker
        rival, tracker.rival, tracker.rival_candidate = tracker.rival, None, None
        points, fstats = scan_to_points(scan, self.config.scan_filter)
        self.counters["n_invalid_beams"] += fstats.n_nonfinite
        self.counters["n_out_of_range_beams"] += fstats.n_out_of_range
        self.counters["n_low_quality_beams"] += fstats.n_low_quality
        stats: dict[str, Any] = {"scan_index": scan.index, "n_points": len(points)}
        zero = np.zeros(3)
        if len(points) < self.config.scan_filter.min_points:
            self.counters["n_skipped_scans"] += 1
            stats["skip_reason"] = f"{len(points)} valid beams"
            stats.update(tracker.schema_stats(points, None, skipped=True))
            pending = TrackedScan(
                scan, points, tracker.last_pose.copy(), zero, False, stats, {}, 0.0, skipped=True
            )
        elif not self.keyframes:
            self.counters["n_scans"] += 1
            tracker.last_odom = None if scan.odometry is None else np.asarray(scan.odometry)
            stats.update(tracker.schema_stats(points, None))
            origin = self.origin.copy()
            pending = TrackedScan(scan, points, origin, zero, True, stats, {}, 0.0, first=True)
        else:
            self.counters["n_scans"] += 1
            prediction = tracker.predict(scan)
            match, prediction, revised = tracker.track_with_revision(points, prediction, rival)
            t = self.config.tracking
            tracker.last_shape = translation_shape(match.icp, t.min_information_ratio)
            pose = match.pose
            tracker.motion = se2.between(tracker.last_pose, pose)
            tracker.last_pose = pose
            match_stats = dict(
                icp_time_ms=match.icp.time_ms,
                iterations=match.icp.iterations,
                n_correspondences=match.icp.n_correspondences,
                final_error_m=match.icp.final_error,
                inlier_ratio=match.inlier_ratio,
                fallback=match.fallback,
                revised_previous=revised,
                **tracker.schema_stats(points, match),
            )
            motion = se2.between(self.graph.poses[-1], pose)
            rule = self.map.is_keyframe(pose)
            pending = TrackedScan(scan, points, pose.copy(), motion, rule, stats, match_stats, 0.0)
        pending.elapsed_ms = 1e3 * (time.perf_counter() - start)
        self._pending = pending
        return pending

    def commit(
        self, tracked: TrackedScan, keyframe: bool | None = None, loop: bool | None = None
    ) -> StepResult:
        """Map the scan of the last :meth:`track`: it becomes a keyframe if ``keyframe`` (``None``:
        the built-in distance/angle rule, ``tracked.keyframe_rule``; the first scan always does);
        at a keyframe, ``loop`` decides whether a loop-closure search runs (``None``: the built-in
        schedule — loop closure enabled and ``attempt_every`` keyframes since the last search;
        ``True``: search now, even with loop closure disabled; ``False``: no search). A search
        verifies the keyframes of :meth:`loop_candidates`. Returns the pose and stats record."""
        if tracked is not self._pending:
            raise AdaptiveSlamError(f"scan {tracked.scan.index} is not the pending tracked scan")
        self._pending = None
        if tracked.skipped:
            return StepResult(tracked.pose.copy(), tracked.stats, skipped=True)
        start = time.perf_counter()
        points, scan, stats = tracked.points, tracked.scan, tracked.stats
        if tracked.first:
            self._add_keyframe(points, scan, self.origin.copy(), loop)
            self.tracker.prev_points = TargetCloud(
                points, self.config.tracking.icp.normal_neighbours
            )
            elapsed = tracked.elapsed_ms + 1e3 * (time.perf_counter() - start)
            stats.update(time_ms=elapsed, is_keyframe=True)
            return StepResult(self.tracker.last_pose.copy(), stats)
        pose = tracked.pose
        closed = False
        is_keyframe = tracked.keyframe_rule if keyframe is None else bool(keyframe)
        rival, self.tracker.rival_candidate = self.tracker.rival_candidate, None
        if is_keyframe:
            closed = self._add_keyframe(points, scan, pose, loop)
            pose = self.tracker.last_pose
            if rival is not None:
                rival.keyframe = len(self.keyframes) - 1
        else:
            self.map.add_scan(scan.timestamp, pose)
        if self.config.tracking.mode == "scan2scan":
            self.tracker.prev_points = TargetCloud(
                points, self.config.tracking.icp.normal_neighbours
            )
        # a closure verified this pose against old keyframes: no runner-up can revise it
        self.tracker.rival = None if closed else rival
        stats.update(
            time_ms=tracked.elapsed_ms + 1e3 * (time.perf_counter() - start),
            **tracked.match,
            is_keyframe=is_keyframe,
            loop_closed=closed,
        )
        return StepResult(pose.copy(), stats)

    # --- results -------------------------------------------------------------------------------
    def trajectory(self) -> Trajectory2D:
        """Poses of every processed scan at the current (loop-closed) keyframe estimates."""
        return self.map.trajectory()

    def global_map(self) -> FloatArray:
        """Map points (N, 2): keyframes at their current poses, inserted in order through the
        redundancy filter, then the radius outlier filter. Cached until a pose changes."""
        return self.map.global_map()

    def local_map(self) -> FloatArray:
        """The current local map points (N, 2) used by scan-to-map tracking: the last
        ``local_map_keyframes`` keyframes and the submaps of the loop closures made among them."""
        return self.map.local_map()

    def loop_candidates(
        self, pose: FloatArray, kf: int | None = None
    ) -> tuple[NDArray[np.int64], FloatArray]:
        """The keyframes a loop search from ``pose`` at keyframe id ``kf`` (default: the next new
        keyframe) would consider: at least ``min_separation_keyframes`` older and within
        ``search_radius_m``, nearest first (a search verifies the first ``max_candidates``).
        Returns their ids and distances in metres."""
        return self.loops.candidates(pose, kf)

    # --- internals -----------------------------------------------------------------------------
    def _wheel_motion(
        self, previous: Keyframe | None, scan: LaserScan, matched: FloatArray | None
    ) -> FloatArray | None:
        """The wheel odometry's motion from the ``previous`` keyframe to this scan, for a
        wheel-odometry edge (``pose_graph.wheel_factors``, with ``use_odometry``); ``None``
        without odometry, or where it disagrees with the ``matched`` motion by more than
        ``wheel_slip_sigmas`` under its noise model (a wheel slip, counted)."""
        pg = self.config.pose_graph
        if not (pg.wheel_factors and self.config.tracking.use_odometry):
            return None
        if previous is None or previous.odometry is None or scan.odometry is None:
            return None
        assert matched is not None
        delta = se2.between(previous.odometry, np.asarray(scan.odometry, dtype=float))
        err = se2.between(delta, matched)
        err[2] = np.arctan2(np.sin(err[2]), np.cos(err[2]))
        if float(np.sqrt(np.sum((err / pg.wheel_sigmas(delta)) ** 2))) > pg.wheel_slip_sigmas:
            self.counters["n_wheel_slips"] += 1
            return None
        self.counters["n_wheel_edges"] += 1
        return delta

    def _add_keyframe(
        self, points: FloatArray, scan: LaserScan, pose: FloatArray, loop: bool | None = None
    ) -> bool:
        """Add a keyframe (and pose-graph node) at ``pose``; try a loop closure (``loop``: the
        controller's decision, ``None``: the built-in schedule). Returns whether one was closed."""
        odometry = None if not self.keyframes else se2.between(self.graph.poses[-1], pose)
        shape = self.tracker.last_shape if odometry is not None else None
        previous = self.keyframes[-1] if self.keyframes else None
        kf = self.map.add(points, scan, pose, odometry, shape)
        wheel = self._wheel_motion(previous, scan, odometry)
        if wheel is not None:
            self.graph.add_wheel_odometry(wheel)
        if self.anchor is not None:
            self.anchor(kf, points, pose)
        lc = self.config.loop_closure
        searching = loop is not None or self.config.loop_closure_enabled
        closed = self.loops.try_close(kf, loop) if searching else False
        self.graph.optimize(extra_iterations=3 if closed else 0)
        if closed and self.graph.prune_last_loop(lc.max_residual_m, lc.max_residual_rad):
            self.counters["n_loop_pruned"] += 1
            closed = False
        self.map.version += 1
        self.tracker.last_pose = self.graph.poses[kf].copy()
        if closed:
            self.counters["n_loop_closures"] += 1
        if self.config.tracking.mode == "scan2map":
            self.map.rebuild_local()
        return closed
