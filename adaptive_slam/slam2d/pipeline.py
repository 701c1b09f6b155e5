"""Incremental 2D ICP SLAM (the AGV paper's Sec. 3.2–3.3, plus scan-to-map tracking and loop
closure).

Per scan: filter the raw beams, predict the pose (constant velocity, or the log's odometry), align
the scan with one of the paper's ICP variants — to the previous scan (``scan2scan``, the paper's
mode) or to a local map of recent keyframes (``scan2map``) — and fall back to a correlative search
when the local match is poor. Keyframes enter a GTSAM pose graph; loop closures are proposed by pose
proximity and accepted only after correlative + ICP verification. The global map is the keyframes'
points at their current (loop-closed) poses, through the paper's redundancy and outlier filters.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from functools import cached_property
from typing import Any

import numpy as np
from numpy.typing import NDArray

from adaptive_slam.datasets.scan import LaserScan
from adaptive_slam.errors import AdaptiveSlamError
from adaptive_slam.geometry import se2
from adaptive_slam.geometry.trajectory import Trajectory2D
from adaptive_slam.icp2d.constrainability import constrainability_and_eigenvalues
from adaptive_slam.icp2d.correlative import (
    CorrelativeOptions,
    LikelihoodGrid,
    correlative_match,
)
from adaptive_slam.icp2d.matchers import IcpOptions, RegistrationResult, register
from adaptive_slam.icp2d.target import TargetCloud
from adaptive_slam.pipeline import ParamSpec, StepResult, clamp_params
from adaptive_slam.slam2d.config import Slam2DConfig
from adaptive_slam.slam2d.filters import (
    RedundancyFilteredMap,
    radius_outlier_filter,
    scan_to_points,
    voxel_downsample,
)
from adaptive_slam.slam2d.pose_graph import PoseGraph2D
from adaptive_slam.slam2d.visibility import RangeView, seen_through_any

FloatArray = NDArray[np.float64]

PARAM_SPACE: tuple[ParamSpec, ...] = (
    ParamSpec("max_correspondence_distance_m", 0.1, 2.0, 0.05),
    ParamSpec("max_iterations", 1, 100, 1, integer=True),
    ParamSpec("keyframe_distance_m", 0.0, 2.0, 0.05),
    ParamSpec("local_map_keyframes", 1, 60, 1, integer=True),
    ParamSpec("min_inlier_ratio", 0.1, 0.95, 0.05),
)


@dataclass
class Keyframe:
    """A scan kept for the map: its filtered points (K, 2) in its own sensor frame, and (made
    on first use, by the free-space test only) their range image ``view``."""

    points: FloatArray
    scan_index: int
    timestamp: float

    @cached_property
    def view(self) -> RangeView:
        return RangeView.from_points(self.points)


@dataclass
class _Match:
    pose: FloatArray
    icp: RegistrationResult
    inlier_ratio: float
    fallback: bool
    conflict_ratio: float = 0.0  # share of points in the local map's seen-through space


@dataclass
class _Rival:
    """The runner-up pose of the last tracked scan, kept for one scan (``revise_previous``):
    ``pose`` in the world, ``motion`` from the scan before, ``rank`` and the chosen pose's
    ``chosen_rank``, ``shape`` of its ICP information, ``keyframe`` id once committed."""

    pose: FloatArray
    motion: FloatArray
    rank: float
    chosen_rank: float
    shape: FloatArray | None
    keyframe: int | None = None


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


def _translation_shape(icp: RegistrationResult, min_ratio: float) -> FloatArray | None:
    """The ICP's translational information (rotation marginalised), in the frame of the aligned
    scan and scaled to a largest eigenvalue of 1 (smaller ones floored at ``min_ratio``)."""
    hess = icp.hessian
    if not icp.success or hess[2, 2] <= 0 or not np.all(np.isfinite(hess)):
        return None
    h_tt = hess[:2, :2] - np.outer(hess[:2, 2], hess[2, :2]) / hess[2, 2]
    evals, evecs = np.linalg.eigh(h_tt)
    if evals[1] <= 0:
        return None
    evals = np.maximum(evals / evals[1], min_ratio)
    rot = se2.rotation(float(icp.transform[2]))  # H is over the target-frame translation
    local = rot.T @ evecs  # eigenvectors in the scan's own frame
    return np.asarray(local @ np.diag(evals) @ local.T)


def _crop(points: FloatArray, centre: FloatArray, radius: float) -> FloatArray:
    return points[np.sum((points - centre[:2]) ** 2, axis=1) <= radius * radius]


class Slam2D:
    """The 2D ICP SLAM; implements the pipeline protocol (``step``, ``params``, ``set_params``,
    ``param_space``). Poses are [x, y, θ] in the frame of the first scan."""

    #: sizes of the constrainability score [θ, x, y] and of the SE(2) pose [x, y, θ]
    score_dim = 3
    pose_dim = 3

    def __init__(self, config: Slam2DConfig | None = None) -> None:
        self.config = config or Slam2DConfig()
        self.graph = PoseGraph2D(self.config.pose_graph)
        self.keyframes: list[Keyframe] = []
        # per processed scan: (timestamp, keyframe id, pose in that keyframe's frame)
        self._track: list[tuple[float, int, FloatArray]] = []
        self._last_pose = np.zeros(3)
        self._motion = np.zeros(3)
        self._last_odom: FloatArray | None = None
        self._prev_points: TargetCloud | None = None
        self._local: TargetCloud | None = None
        # the local map's keyframes as (pose, range image), with free_space_weight only
        self._local_views: list[tuple[FloatArray, RangeView]] = []
        self._map_cache: tuple[int, FloatArray] | None = None
        self._version = 0
        self._since_loop_attempt = 0
        self._last_shape: FloatArray | None = None
        self._odometry_predicted = False  # whether the current scan's prediction is odometry's
        self._speeds: list[float] = []
        self._pending: TrackedScan | None = None
        self._candidates: list[_Match] = []  # every match the current scan's search refined
        self._rival: _Rival | None = None  # the previous scan's runner-up, for revise_previous
        self._rival_candidate: _Rival | None = None  # the pending scan's, until it is committed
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
            "n_revision_checks": 0,
            "n_revisions": 0,
        }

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
            self._rebuild_local_map()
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
        rival, self._rival, self._rival_candidate = self._rival, None, None
        points, fstats = scan_to_points(scan, self.config.scan_filter)
        self.counters["n_invalid_beams"] += fstats.n_nonfinite
        self.counters["n_out_of_range_beams"] += fstats.n_out_of_range
        self.counters["n_low_quality_beams"] += fstats.n_low_quality
        stats: dict[str, Any] = {"scan_index": scan.index, "n_points": len(points)}
        zero = np.zeros(3)
        if len(points) < self.config.scan_filter.min_points:
            self.counters["n_skipped_scans"] += 1
            stats["skip_reason"] = f"{len(points)} valid beams"
            stats.update(self._schema_stats(points, None, skipped=True))
            pending = TrackedScan(
                scan, points, self._last_pose.copy(), zero, False, stats, {}, 0.0, skipped=True
            )
        elif not self.keyframes:
            self.counters["n_scans"] += 1
            self._last_odom = None if scan.odometry is None else np.asarray(scan.odometry)
            stats.update(self._schema_stats(points, None))
            pending = TrackedScan(scan, points, zero, zero, True, stats, {}, 0.0, first=True)
        else:
            self.counters["n_scans"] += 1
            prediction = self._predict(scan)
            match, prediction, revised = self._track_with_revision(points, prediction, rival)
            t = self.config.tracking
            self._last_shape = _translation_shape(match.icp, t.min_information_ratio)
            pose = match.pose
            self._motion = se2.between(self._last_pose, pose)
            self._last_pose = pose
            match_stats = dict(
                icp_time_ms=match.icp.time_ms,
                iterations=match.icp.iterations,
                n_correspondences=match.icp.n_correspondences,
                final_error_m=match.icp.final_error,
                inlier_ratio=match.inlier_ratio,
                fallback=match.fallback,
                revised_previous=revised,
                **self._schema_stats(points, match),
            )
            motion = se2.between(self.graph.poses[-1], pose)
            rule = self._is_keyframe(pose)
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
            self._add_keyframe(points, scan, np.zeros(3), loop)
            self._prev_points = TargetCloud(points, self.config.tracking.icp.normal_neighbours)
            elapsed = tracked.elapsed_ms + 1e3 * (time.perf_counter() - start)
            stats.update(time_ms=elapsed, is_keyframe=True)
            return StepResult(np.zeros(3), stats)
        pose = tracked.pose
        closed = False
        is_keyframe = tracked.keyframe_rule if keyframe is None else bool(keyframe)
        rival, self._rival_candidate = self._rival_candidate, None
        if is_keyframe:
            closed = self._add_keyframe(points, scan, pose, loop)
            pose = self._last_pose
            if rival is not None:
                rival.keyframe = len(self.keyframes) - 1
        else:
            kf = len(self.keyframes) - 1
            self._track.append((scan.timestamp, kf, se2.between(self.graph.poses[kf], pose)))
        if self.config.tracking.mode == "scan2scan":
            self._prev_points = TargetCloud(points, self.config.tracking.icp.normal_neighbours)
        # a closure verified this pose against old keyframes: no runner-up can revise it
        self._rival = None if closed else rival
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
        if not self._track:
            return Trajectory2D(np.zeros(0), np.zeros((0, 3)))
        kf_poses = self.graph.poses
        times = np.array([t for t, _, _ in self._track])
        ids = np.array([k for _, k, _ in self._track])
        rel = np.array([r for _, _, r in self._track])
        return Trajectory2D(times, se2.compose_many(kf_poses[ids], rel))

    def global_map(self) -> FloatArray:
        """Map points (N, 2): keyframes at their current poses, inserted in order through the
        redundancy filter, then the radius outlier filter. Cached until a pose changes."""
        if self._map_cache is not None and self._map_cache[0] == self._version:
            return self._map_cache[1]
        mf = self.config.map_filter
        gmap = RedundancyFilteredMap(mf.d_min_m)
        for kf, p in zip(self.keyframes, self.graph.poses, strict=True):
            gmap.insert(se2.transform_points(p, kf.points))
        pts = radius_outlier_filter(gmap.points, mf.outlier_radius_m, mf.outlier_min_neighbours)
        self._map_cache = (self._version, pts)
        return pts

    def local_map(self) -> FloatArray:
        """The current local map points (N, 2) used by scan-to-map tracking: the last
        ``local_map_keyframes`` keyframes and the submaps of the loop closures made among them."""
        return np.zeros((0, 2)) if self._local is None else self._local.points

    # --- internals -----------------------------------------------------------------------------
    def _predict(self, scan: LaserScan) -> FloatArray:
        self._odometry_predicted = False
        if self.config.tracking.use_odometry and scan.odometry is not None:
            odom = np.asarray(scan.odometry, dtype=float)
            if self._last_odom is not None:
                delta = se2.between(self._last_odom, odom)
                self._last_odom = odom
                self._odometry_predicted = True
                return se2.compose(self._last_pose, delta)
            self._last_odom = odom
        return se2.compose(self._last_pose, self._motion)

    def _target_and_frame(self) -> tuple[TargetCloud, FloatArray]:
        """What a scan is aligned to — the previous scan (scan2scan) or the local map — and the
        pose of that target's frame in the world."""
        if self.config.tracking.mode == "scan2scan":
            assert self._prev_points is not None
            return self._prev_points, self._last_pose
        assert self._local is not None
        return self._local, np.zeros(3)

    def _track_branch(self, points: FloatArray, prediction: FloatArray) -> tuple[_Match, float]:
        """Match a scan from ``prediction`` against the current target; its rank."""
        self._candidates = []
        match = self._resolve_degeneracy(points, self._match(points, prediction))
        return match, self._rank(match, prediction)

    def _track_with_revision(
        self, points: FloatArray, prediction: FloatArray, rival: _Rival | None
    ) -> tuple[_Match, FloatArray, bool]:
        """Match the scan; with a runner-up for the previous scan (``revise_previous``), also
        match it as if the previous scan had been at the runner-up pose — its local map, its
        motion — and keep the branch whose two ranks (previous scan + this one) sum higher.

        Single-scan ranking rarely errs on a correct map, but when it does (two near-equal fits,
        a corridor a metre on), the next scans are matched against the wrong map from a wrong
        prediction and the error cascades; the next scan is usually what tells the two apart.
        Taking the runner-up moves the previous keyframe (its odometry edge is replaced) and
        rebuilds the local map. Returns the match, the prediction it ranked against, and
        whether the previous scan was revised."""
        t = self.config.tracking
        speeds = list(self._speeds) if rival is not None else []  # branch B starts from these
        match, rank = self._track_branch(points, prediction)
        candidates = self._candidates
        revised = False
        if rival is not None:
            self.counters["n_revision_checks"] += 1
            saved = (self._last_pose, self._motion, self._local, self._local_views, self._speeds)
            counters = dict(self.counters)
            delta = (
                se2.between(self._last_pose, prediction)
                if self._odometry_predicted
                else rival.motion
            )
            self._last_pose, self._motion, self._speeds = rival.pose, rival.motion, speeds
            if rival.keyframe is not None:
                self._local, self._local_views = self._build_local_map({rival.keyframe: rival.pose})
            prediction_b = se2.compose(rival.pose, delta)
            match_b, rank_b = self._track_branch(points, prediction_b)
            self.counters.update(counters)  # the searches of the branch not taken are not counted
            if rival.rank + rank_b > rival.chosen_rank + rank:
                self.counters["n_revisions"] += 1
                self._revise_previous(rival)
                match, prediction, revised = match_b, prediction_b, True
                candidates = self._candidates
            else:
                (self._last_pose, self._motion, self._local, self._local_views, self._speeds) = (
                    saved
                )
        if t.revise_previous and t.mode == "scan2map":
            self._rival_candidate = self._runner_up(match, rank, prediction, candidates)
        return match, prediction, revised

    def _runner_up(
        self, match: _Match, rank: float, prediction: FloatArray, candidates: list[_Match]
    ) -> _Rival | None:
        """The best-ranked candidate at least ``rival_min_m`` / ``rival_min_rad`` away from the
        chosen pose and within ``revision_margin`` of its rank, if any."""
        t = self.config.tracking
        best: tuple[float, _Match] | None = None
        for c in candidates:
            if not c.icp.success:
                continue
            d = se2.between(match.pose, c.pose)
            if np.hypot(d[0], d[1]) <= t.rival_min_m and abs(d[2]) <= t.rival_min_rad:
                continue
            r = self._rank(c, prediction)
            if r >= rank - t.revision_margin and (best is None or r > best[0]):
                best = (r, c)
        if best is None:
            return None
        r, c = best
        shape = _translation_shape(c.icp, t.min_information_ratio)
        return _Rival(c.pose.copy(), se2.between(self._last_pose, c.pose), r, rank, shape)

    def _revise_previous(self, rival: _Rival) -> None:
        """Move the previous scan to its runner-up pose (the branch state is already set)."""
        if rival.keyframe is not None:
            kf = rival.keyframe
            odometry = se2.between(self.graph.poses[kf - 1], rival.pose)
            self.graph.replace_last_odometry(odometry, rival.shape)
            self._version += 1
            self._last_pose = self.graph.poses[kf].copy()
        else:
            t_scan, kf, _ = self._track[-1]
            self._track[-1] = (t_scan, kf, se2.between(self.graph.poses[kf], rival.pose))

    def _match(self, points: FloatArray, prediction: FloatArray) -> _Match:
        t = self.config.tracking
        target, frame = self._target_and_frame()
        best: _Match | None = None
        if t.fallback != "always":
            # local hypotheses, in order: the prediction, its translation alone, its rotation
            # alone, and no motion. Logs that keep a scan per metre or per turn alternate straight
            # runs and turns on the spot, which defeats a single constant-velocity guess; the
            # first hypothesis whose match is good wins, so a straight corridor (where every
            # along-axis shift fits) keeps the predicted motion rather than stopping.
            slid = False
            for guess in self._hypotheses(prediction, frame):
                m = self._refine(points, target, guess, frame, fallback=False)
                self._candidates.append(m)
                if best is None or self._rank(m, prediction) > self._rank(best, prediction):
                    best = m
                if best.inlier_ratio >= t.good_match_ratio and best.icp.success and not slid:
                    if not t.slide_check_enabled:
                        return best
                    move = se2.between(guess, best.icp.transform)
                    if best is m and np.hypot(move[0], move[1]) <= t.slide_check_m:
                        return best
                    # ICP travelled far from its guess: the guess was wrong, or ICP slid along
                    # a self-similar structure into the wrong minimum; compare with the other
                    # hypotheses and the correlative search before accepting it
                    slid = True
            self.counters["n_slides" if slid else "n_poor_matches"] += 1
        if t.fallback == "never" and best is not None:
            return best
        peaks = self._correlative(points, prediction, target, frame)
        self._candidates += peaks
        alt = max(peaks, key=lambda m: self._rank(m, prediction))  # the first on ties
        if best is None or (
            self._rank(alt, prediction) > self._rank(best, prediction) + t.fallback_margin
        ):
            self.counters["n_fallbacks_used"] += 1
            return alt
        return best

    def _rank(self, match: _Match, prediction: FloatArray) -> float:
        """How a candidate match compares with the others: its inlier ratio (less
        ``free_space_weight`` times its share of points in seen-through space), less
        ``prior_weight_per_m`` (``odometry_prior_weight_per_m`` with ``use_odometry``) per metre
        of distance from the prediction (rotation counted at
        ``prior_m_per_rad``), so that between near-equal fits the one the motion agrees with
        wins."""
        t = self.config.tracking
        weight = t.odometry_prior_weight_per_m if self._odometry_predicted else t.prior_weight_per_m
        score = match.inlier_ratio - t.free_space_weight * match.conflict_ratio
        if weight is None:
            return score
        d = se2.between(prediction, match.pose)
        dist = float(np.hypot(d[0], d[1])) + t.prior_m_per_rad * abs(float(d[2]))
        return score - weight * dist

    def _correlative(
        self, points: FloatArray, prediction: FloatArray, target: TargetCloud, frame: FloatArray
    ) -> list[_Match]:
        """The correlative search around the prediction, refined by ICP: its best pose and, with
        ``correlative_peaks`` > 1, the next-best distinct peaks (more than 0.5 m or 0.1 rad from
        those found, scoring at least ``correlative_peak_ratio`` of the best), each refined."""
        t = self.config.tracking
        self.counters["n_fallbacks"] += 1
        # the window spans both "no motion" and the prediction: centred half-way, grown by half the
        # predicted motion (a log that keeps a scan per metre or per turn alternates the two)
        half = 0.5 * se2.between(self._last_pose, prediction)
        centre = se2.between(frame, se2.compose(self._last_pose, half))
        opts = replace(
            t.correlative,
            window_xy_m=t.correlative.window_xy_m + float(np.hypot(half[0], half[1])),
            window_theta_rad=min(np.pi, t.correlative.window_theta_rad + abs(float(half[2]))),
        )
        src = _crop(points, np.zeros(3), opts.max_range_m)
        if len(src) < 3:
            src = points
        grid = self._grid_for(target, centre, src, opts)
        coarse = correlative_match(src, grid, centre, opts)
        found = [coarse.transform]
        for _ in range(t.correlative_peaks - 1):
            floor = t.correlative_peak_ratio * coarse.score
            peak = correlative_match(src, grid, centre, opts, min_score=floor, exclude=found)
            if peak.score < floor or peak.score <= 0:
                break
            found.append(peak.transform)
        return [self._refine(points, target, x, frame, fallback=True) for x in found]

    def _resolve_degeneracy(self, points: FloatArray, match: _Match) -> _Match:
        """Motion prior along a direction the scan cannot observe (``drive_or_turn``).

        In a straight corridor every shift along the axis fits the map equally well, so the match
        says nothing about it. A wheeled robot between two kept scans either drove (small turn) or
        turned (large turn): the along-axis translation is then taken from the prior — the
        robot's recent speed (median step length of well-constrained, straight steps) along its
        heading when it drove, zero when it turned — and ICP refines only the observable part.
        """
        t = self.config.tracking
        rel = se2.between(self._last_pose, match.pose)
        shape = _translation_shape(match.icp, 1e-12)
        weak = None
        if shape is not None:
            evals, evecs = np.linalg.eigh(shape)
            if evals[0] < t.degenerate_ratio:
                weak = evecs[:, 0]  # in the scan's frame
        straight = abs(rel[2]) < t.turn_threshold_rad
        if weak is None:
            if straight and match.icp.success:
                self._speeds.append(float(np.hypot(rel[0], rel[1])))
                del self._speeds[: -t.speed_window]
            return match
        self.counters["n_degenerate"] += 1
        if t.motion_prior != "drive_or_turn":
            return match
        speed = float(np.median(self._speeds)) if (straight and self._speeds) else 0.0
        # prior translation in the previous pose's frame: forward along the new heading
        heading = rel[2]
        prior_t = speed * np.array([np.cos(heading), np.sin(heading)])
        weak_prev = se2.rotation(heading) @ weak  # weak axis in the previous pose's frame
        t_new = rel[:2] + weak_prev * float(weak_prev @ (prior_t - rel[:2]))
        guess_world = se2.compose(self._last_pose, np.array([t_new[0], t_new[1], rel[2]]))
        target, frame = self._target_and_frame()
        icp_opts = replace(t.icp, degeneracy_ratio=t.degenerate_ratio)
        remapped = self._refine(
            points, target, se2.between(frame, guess_world), frame, match.fallback, icp_opts
        )
        return remapped if remapped.inlier_ratio >= t.good_match_ratio else match

    def _schema_stats(
        self, points: FloatArray, match: _Match | None, skipped: bool = False
    ) -> dict[str, Any]:
        """The common stats schema (``adaptive_slam.pipeline.STATS_KEYS``) of one scan; with a
        ``match``, less ``icp_time_ms`` and ``iterations``, which the match record already holds.
        The constrainability score [θ, x, y] and the eigenvalues of H = JᵀJ come from the final
        match's pairs, re-found by one nearest-neighbour query at the registered pose (the matcher
        does not return them): point-to-line pairs for ``gn_p2pl``, point-to-point otherwise. A
        first scan is scored against itself; a skipped one gets zeros. ρ is the ICP's final mean
        correspondence distance (NaN without a registration); healthy = converged and the inlier
        ratio at the good-match threshold."""
        t = self.config.tracking
        out: dict[str, Any] = dict(
            icp_time_ms=0.0,
            compute_cost=0.0,
            residual=float("nan"),
            n_down=len(points),
            n_match=0,
            iterations=0,
            constrainability=np.zeros(3),
            hessian_eigenvalues=np.zeros(3),
            healthy=not skipped,
        )
        if skipped:
            return out
        if match is None:
            target, x = TargetCloud(points, t.icp.normal_neighbours), np.zeros(3)
        else:
            target, x = self._target_and_frame()[0], match.icp.transform  # x: target frame
        dist, idx = target.nearest(se2.transform_points(x, points))
        max_d = t.icp.max_correspondence_distance_m
        mask = np.isfinite(dist) if max_d is None else dist <= max_d
        if t.variant == "gn_p2pl":
            normals = target.normals[idx[mask]] @ se2.rotation(float(x[2]))  # rows Rᵀn: sensor
            c, eig = constrainability_and_eigenvalues(points[mask], normals)
        else:
            c, eig = constrainability_and_eigenvalues(p2p_points=points[mask])
        out.update(constrainability=c, hessian_eigenvalues=eig)
        if match is None:
            return out
        icp = match.icp
        for key in ("icp_time_ms", "iterations"):
            del out[key]
        out.update(
            compute_cost=float(len(points) * icp.iterations),
            residual=float(icp.final_error),
            n_match=int(icp.n_correspondences),
            healthy=bool(icp.converged and match.inlier_ratio >= t.good_match_ratio),
        )
        return out

    def _hypotheses(self, prediction: FloatArray, frame: FloatArray) -> list[FloatArray]:
        last = self._last_pose
        m = self._motion
        guesses = [prediction]
        if self.config.tracking.use_odometry:
            guesses.append(last)
        elif self.config.tracking.local_hypotheses == "all":
            guesses += [
                se2.compose(last, np.array([m[0], m[1], 0.0])),
                se2.compose(last, np.array([0.0, 0.0, m[2]])),
                last,
            ]
        return [se2.between(frame, g) for g in guesses]

    def _refine(
        self,
        points: FloatArray,
        target: TargetCloud,
        initial: FloatArray,
        frame: FloatArray,
        fallback: bool,
        options: IcpOptions | None = None,
    ) -> _Match:
        """ICP from ``initial`` (in the target's frame) and the share of points within the inlier
        distance afterwards; the pose is returned in the world frame."""
        t = self.config.tracking
        icp = register(points, target, initial, variant=t.variant, options=options or t.icp)
        dist, _ = target.nearest(se2.transform_points(icp.transform, points))
        hit = dist <= t.inlier_distance_m
        pose = se2.compose(frame, icp.transform)
        conflict = 0.0
        if target is self._local and self._local_views:
            # points near the sensor are mostly people and doors (FHW: 98 of 180 beams under 1 m
            # for two scans); there they lie in every keyframe's free space at the true pose
            far = ~hit & (np.einsum("ij,ij->i", points, points) >= t.free_space_min_range_m**2)
            world = se2.transform_points(pose, points[far])
            seen = seen_through_any(world, self._local_views, t.free_space_margin_m)
            conflict = float(np.count_nonzero(seen)) / len(points)
        return _Match(pose, icp, float(np.mean(hit)), fallback, conflict)

    def _grid_for(
        self, target: TargetCloud, centre: FloatArray, src: FloatArray, opts: CorrelativeOptions
    ) -> LikelihoodGrid:
        # the grid spans the target cropped to the scan's actual reach around the window, plus the
        # window: target points beyond it cannot be reached by any source point in any window pose
        reach = float(np.sqrt((src**2).sum(axis=1).max())) + opts.window_xy_m
        pts = _crop(target.points, centre, reach)
        if len(pts) < 3:
            pts = target.points
        return LikelihoodGrid(pts, opts, opts.window_xy_m)

    def _is_keyframe(self, pose: FloatArray) -> bool:
        t = self.config.tracking
        rel = se2.between(self.graph.poses[-1], pose)
        return bool(
            np.hypot(rel[0], rel[1]) >= t.keyframe_distance_m or abs(rel[2]) >= t.keyframe_angle_rad
        )

    def _add_keyframe(
        self, points: FloatArray, scan: LaserScan, pose: FloatArray, loop: bool | None = None
    ) -> bool:
        """Add a keyframe (and pose-graph node) at ``pose``; try a loop closure (``loop``: the
        controller's decision, ``None``: the built-in schedule). Returns whether one was closed."""
        odometry = None if not self.keyframes else se2.between(self.graph.poses[-1], pose)
        self.keyframes.append(Keyframe(points, scan.index, scan.timestamp))
        kf = self.graph.add_node(pose, odometry, self._last_shape if odometry is not None else None)
        self._track.append((scan.timestamp, kf, np.zeros(3)))
        lc = self.config.loop_closure
        searching = loop is not None or self.config.loop_closure_enabled
        closed = self._try_loop_closure(kf, loop) if searching else False
        self.graph.optimize(extra_iterations=3 if closed else 0)
        if closed and self.graph.prune_last_loop(lc.max_residual_m, lc.max_residual_rad):
            self.counters["n_loop_pruned"] += 1
            closed = False
        self._version += 1
        self._last_pose = self.graph.poses[kf].copy()
        if closed:
            self.counters["n_loop_closures"] += 1
        if self.config.tracking.mode == "scan2map":
            self._rebuild_local_map()
        return closed

    def _rebuild_local_map(self) -> None:
        self._local, self._local_views = self._build_local_map()

    def _build_local_map(
        self, moved: dict[int, FloatArray] | None = None
    ) -> tuple[TargetCloud, list[tuple[FloatArray, RangeView]]]:
        """The local map at the current keyframe poses (``moved``: other poses for some), and its
        keyframes' sensor poses and range images."""
        t = self.config.tracking
        first = max(0, len(self.keyframes) - t.local_map_keyframes)
        poses = self.graph.poses
        moved = moved or {}
        ids = set(range(first, len(self.keyframes)))
        ids.update(self._loop_submap_ids(first))
        at = {i: moved.get(i, poses[i]) for i in sorted(ids)}
        parts = [se2.transform_points(p, self.keyframes[i].points) for i, p in at.items()]
        pts = voxel_downsample(np.vstack(parts), t.local_map_voxel_m)
        # the range images only where the free-space test will read them
        views = [(p, self.keyframes[i].view) for i, p in at.items()] if t.free_space_weight else []
        return TargetCloud(pts, t.icp.normal_neighbours), views

    def _loop_submap_ids(self, first: int) -> list[int]:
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

    def loop_candidates(
        self, pose: FloatArray, kf: int | None = None
    ) -> tuple[NDArray[np.int64], FloatArray]:
        """The keyframes a loop search from ``pose`` at keyframe id ``kf`` (default: the next new
        keyframe) would consider: at least ``min_separation_keyframes`` older and within
        ``search_radius_m``, nearest first (a search verifies the first ``max_candidates``).
        Returns their ids and distances in metres."""
        lc = self.config.loop_closure
        kf = len(self.keyframes) if kf is None else kf
        old = self.graph.poses[: max(kf - lc.min_separation_keyframes, 0)]
        dist = np.hypot(old[:, 0] - pose[0], old[:, 1] - pose[1])
        order = np.argsort(dist)
        order = order[dist[order] <= lc.search_radius_m]
        return order.astype(np.int64), dist[order]

    def _try_loop_closure(self, kf: int, decision: bool | None = None) -> bool:
        lc = self.config.loop_closure
        self._since_loop_attempt += 1
        due = self._since_loop_attempt >= lc.attempt_every if decision is None else decision
        if not due or kf <= lc.min_separation_keyframes:
            return False
        ids, _ = self.loop_candidates(self.graph.poses[kf], kf)
        candidates = [int(i) for i in ids[: lc.max_candidates]]
        if not candidates:
            return False
        self._since_loop_attempt = 0
        points = self.keyframes[kf].points
        for cand in candidates:
            self.counters["n_loop_attempts"] += 1
            relative = self._verify_loop(cand, kf, points)
            if relative is not None:
                self.graph.add_loop(cand, kf, relative)
                return True
        return False

    def _verify_loop(self, cand: int, kf: int, points: FloatArray) -> FloatArray | None:
        lc, t = self.config.loop_closure, self.config.tracking
        poses = self.graph.poses
        lo = max(0, cand - lc.submap_half_width)
        hi = min(kf - lc.min_separation_keyframes, cand + lc.submap_half_width + 1)
        parts = [
            se2.transform_points(se2.between(poses[cand], poses[j]), self.keyframes[j].points)
            for j in range(lo, hi)
        ]
        initial = se2.between(poses[cand], poses[kf])
        opts = replace(
            t.correlative, window_xy_m=lc.window_xy_m, window_theta_rad=lc.window_theta_rad
        )
        src = _crop(points, np.zeros(3), opts.max_range_m)
        reach = float(np.sqrt((src**2).sum(axis=1).max())) if len(src) else 0.0
        submap = _crop(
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
        target = TargetCloud(submap, t.icp.normal_neighbours)
        icp = register(points, target, coarse.transform, variant=t.variant, options=t.icp)
        if not icp.success:
            return None
        dist, _ = target.nearest(se2.transform_points(icp.transform, points))
        if float(np.mean(dist <= t.inlier_distance_m)) < lc.min_inlier_ratio:
            return None
        # plausibility gate: the correction a loop implies must fit the drift that the path
        # between the two keyframes can have accumulated; in a Manhattan building a scan also
        # fits a corridor turned by 90°, and such a closure would fold the map
        correction = se2.between(initial, icp.transform)
        travel = self._travel(cand, kf)
        if abs(correction[2]) > lc.max_correction_rad + lc.correction_rad_per_m * travel:
            self.counters["n_loop_rejected"] += 1
            return None
        if np.hypot(correction[0], correction[1]) > (
            lc.max_correction_m + lc.correction_m_per_m * travel
        ):
            self.counters["n_loop_rejected"] += 1
            return None
        return icp.transform

    def _travel(self, i: int, j: int) -> float:
        """Path length (m) between keyframes i < j along the current pose estimates."""
        poses = self.graph.poses[i : j + 1]
        return float(np.hypot(*np.diff(poses[:, :2], axis=0).T).sum())
