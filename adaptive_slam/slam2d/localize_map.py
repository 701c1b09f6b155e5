"""Localization on a saved map: track a log against the ``map.npy`` an earlier ``slam2d`` run
wrote (``adaptive-slam slam2d --localize-on DIR``), with no map update and no keyframe saved.

Two localizers. The default, :class:`AnchoredLocalizer` (``localization.local_slam``), runs the
log through the SLAM in the map's frame and ties each of its keyframes to the saved map by a
prior factor where the keyframe's scan matches the map (the pure-localization mode of
Cartographer-style systems: a local SLAM whose keyframes stay in memory); where the robot sees
what the map lacks, the local SLAM carries the pose, and the graph pulls it back onto the map
wherever the map is in view. :class:`MapLocalizer` (``localization.local_slam=false``) matches
each scan on its own, as follows.

Each scan is filtered as in the SLAM, predicted from the log's odometry (``use_odometry`` and a
scan that has it; constant velocity otherwise) and aligned to the fixed map by the SLAM's ICP
variant from the prediction. A match is good when at least ``good_match_ratio`` of the scan's
points lie within ``inlier_distance_m`` of the map; otherwise, and for the first scan (whose
pose is only the configured initial pose), the correlative search runs over its window around
the prediction and ICP refines its best pose; of the two results the one ranked higher (inlier
ratio less the prior weight per metre from the prediction, as in the SLAM) is kept, unless
fewer than ``min_inlier_ratio`` of its points lie on the map: such a scan sees mostly what the
map lacks (a part the mapping run saw only from afar), ICP would slide it onto what the map has
(back along a corridor), and the prediction is kept instead. The map frame is the mapping
run's: its first scan's sensor pose is the origin.

With ``recent_scans`` = N > 0 (the default, :data:`~adaptive_slam.slam2d.config.RECENT_SCANS`)
ICP aligns each scan to the saved map together with the last N localized scans (in the map frame,
as localized; kept in memory only — the saved map is never changed and no keyframe is made), and
the inlier ratio is taken on that same target. Where the robot sees what the saved map lacks
(rooms the mapping run passed by), the recent scans hold the match the way scan-to-scan matching
would, instead of letting it slide onto the little of the map in view; where the map is in view it
anchors the pose. Measured on the shared raw logs, half mapped and half localized (BENCHMARKS §3,
session 11). N = 0 is the map-only localizer.

With ``global_search`` (a kidnapped robot: the initial pose is unknown), the first scan is
searched over the whole map instead: the correlative search runs on a likelihood grid of the
whole map, from start poses tiling the map's bounding box (two search windows apart) and every
heading (two angular windows apart), and ICP refines the ``GLOBAL_CANDIDATES`` best-scoring
poses; the one with the most inliers is the start.
"""

from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from adaptive_slam.datasets.log import ScanLog
from adaptive_slam.datasets.scan import LaserScan
from adaptive_slam.errors import InputFormatError
from adaptive_slam.geometry import se2
from adaptive_slam.geometry.trajectory import Trajectory2D
from adaptive_slam.icp2d.correlative import LikelihoodGrid, correlative_match
from adaptive_slam.icp2d.matchers import register
from adaptive_slam.icp2d.target import TargetCloud
from adaptive_slam.slam2d.config import RECENT_SCANS, Slam2DConfig
from adaptive_slam.slam2d.filters import scan_to_points
from adaptive_slam.slam2d.slam import Slam2D
from adaptive_slam.slam2d.tracking import translation_shape

FloatArray = NDArray[np.float64]

#: The file of a ``slam2d`` output folder that localization reads.
MAP_FILE = "map.npy"
#: Poses of the global search refined by ICP.
GLOBAL_CANDIDATES = 8
#: A map whose likelihood grid has at most this many cells (a 0.05 m grid of about 140 m ×
#: 140 m; two float32 fields, 64 MB) keeps one grid for every correlative search; a larger one
#: builds the part each search reaches.
WHOLE_GRID_CELLS = 8_000_000


def read_saved_map(folder: str | Path) -> FloatArray:
    """The map points (N, 2) of a ``slam2d`` output folder (its ``map.npy``); raises
    ``InputFormatError`` naming the file when it is missing or not an (N, 2) finite array."""
    path = Path(folder) / MAP_FILE
    if not path.is_file():
        raise InputFormatError(path, None, "no saved map here (--localize-on takes a slam2d --out)")
    try:
        points = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as exc:
        raise InputFormatError(path, None, f"not a NumPy array file ({exc})") from None
    if points.ndim != 2 or points.shape[1] != 2 or not np.issubdtype(points.dtype, np.number):
        raise InputFormatError(path, None, f"expected N x 2 map points, got shape {points.shape}")
    points = np.asarray(points, dtype=float)
    if not np.all(np.isfinite(points)):
        raise InputFormatError(path, None, "NaN or infinite map point")
    if len(points) < 3:
        raise InputFormatError(path, None, f"{len(points)} map points; at least 3 are needed")
    return points


@dataclass
class LocalizedScan:
    """One scan's result: its ``pose`` in the map frame, the share of its points within the
    inlier distance of the map, and whether the correlative search gave the pose."""

    pose: FloatArray
    inlier_ratio: float
    correlative: bool


@dataclass
class MapLocalizer:
    """Tracks scans against fixed ``map_points`` (N, 2); see the module docstring."""

    map_points: FloatArray
    config: Slam2DConfig
    initial_pose: FloatArray
    global_search: bool = False
    min_inlier_ratio: float = 0.0
    recent_scans: int = RECENT_SCANS
    counters: dict[str, int] = field(default_factory=dict)

    def __post_init__(self) -> None:
        t = self.config.tracking
        self.target = TargetCloud(self.map_points, normal_neighbours=t.icp.normal_neighbours)
        self.pose = np.asarray(self.initial_pose, dtype=float).reshape(3).copy()
        self._motion = np.zeros(3)
        self._last_odom: FloatArray | None = None
        self._started = False
        self._whole: LikelihoodGrid | None = None
        self._recent: deque[FloatArray] = deque(maxlen=max(self.recent_scans, 1))
        self._with_recent: TargetCloud | None = None  # the map plus the recent scans
        for key in (
            "n_skipped_scans",
            "n_correlative",
            "n_correlative_used",
            "n_poor_matches",
            "n_global_searches",
            "n_prediction_kept",
        ):
            self.counters.setdefault(key, 0)

    def step(self, scan: LaserScan) -> LocalizedScan | None:
        """Localize one scan (``None``: too few beams after filtering; skipped and counted)."""
        points, _ = scan_to_points(scan, self.config.scan_filter)
        if len(points) < self.config.scan_filter.min_points:
            self.counters["n_skipped_scans"] += 1
            return None
        prediction, weight = self._predict(scan)
        t = self.config.tracking
        best = None
        if self._started:
            best = self._refine(points, prediction)
        elif self.global_search:
            best = self._global(points)
        if best is None or best[1] < t.good_match_ratio:
            if best is not None:
                self.counters["n_poor_matches"] += 1
            alt = self._correlative(points, prediction)
            if best is None or self._rank(alt, prediction, weight) > self._rank(
                best, prediction, weight
            ):
                self.counters["n_correlative_used"] += 1
                best = (alt[0], alt[1], True)
        assert best is not None
        if self._started and best[1] < self.min_inlier_ratio:
            # the scan sees mostly what the map lacks: a match would slide onto what it has
            self.counters["n_prediction_kept"] += 1
            best = (prediction, best[1], False)
        pose, ratio, used_correlative = best
        if self._started:
            self._motion = se2.between(self.pose, pose)
        self.pose, self._started = pose, True
        if self.recent_scans > 0:
            self._recent.append(se2.transform_points(pose, points))
            self._with_recent = TargetCloud(
                np.vstack([self.map_points, *self._recent]), t.icp.normal_neighbours
            )
        return LocalizedScan(pose.copy(), ratio, used_correlative)

    def _predict(self, scan: LaserScan) -> tuple[FloatArray, float | None]:
        t = self.config.tracking
        if t.use_odometry and scan.odometry is not None:
            odom = np.asarray(scan.odometry, dtype=float)
            last, self._last_odom = self._last_odom, odom
            if last is not None:
                return se2.compose(
                    self.pose, se2.between(last, odom)
                ), t.odometry_prior_weight_per_m
        return se2.compose(self.pose, self._motion), t.prior_weight_per_m

    def _refine(self, points: FloatArray, guess: FloatArray) -> tuple[FloatArray, float, bool]:
        t = self.config.tracking
        target = self.target if self._with_recent is None else self._with_recent
        icp = register(points, target, guess, variant=t.variant, options=t.icp)
        pose = icp.transform if icp.success else guess
        dist, _ = target.nearest(se2.transform_points(pose, points))
        return np.asarray(pose, dtype=float), float(np.mean(dist <= t.inlier_distance_m)), False

    def _correlative(
        self, points: FloatArray, centre: FloatArray
    ) -> tuple[FloatArray, float, bool]:
        self.counters["n_correlative"] += 1
        opts = self.config.tracking.correlative
        src = points[np.einsum("ij,ij->i", points, points) <= opts.max_range_m**2]
        if len(src) < 3:
            src = points
        grid = self._whole_grid(force=False)
        if grid is None:
            reach = float(np.sqrt((src**2).sum(axis=1).max())) + opts.window_xy_m
            near = self.map_points[np.hypot(*(self.map_points - centre[:2]).T) <= reach]
            grid = LikelihoodGrid(
                near if len(near) >= 3 else self.map_points, opts, opts.window_xy_m
            )
        coarse = correlative_match(src, grid, centre, opts)
        pose, ratio, _ = self._refine(points, coarse.transform)
        return pose, ratio, True

    def _whole_grid(self, force: bool) -> LikelihoodGrid | None:
        """The likelihood grid of the whole map, built once; ``None`` where it would exceed
        :data:`WHOLE_GRID_CELLS` cells, unless ``force`` (the global search needs it)."""
        if self._whole is None:
            opts = self.config.tracking.correlative
            pad = 2.0 * opts.window_xy_m + (opts.coarse_factor + 2) * opts.resolution_m
            extent = np.ptp(self.map_points, axis=0) + 2.0 * pad
            if not force and np.prod(extent / opts.resolution_m + 1) > WHOLE_GRID_CELLS:
                return None
            self._whole = LikelihoodGrid(self.map_points, opts, opts.window_xy_m)
        return self._whole

    def _global(self, points: FloatArray) -> tuple[FloatArray, float, bool]:
        """The whole-map search of the first scan (see the module docstring)."""
        self.counters["n_global_searches"] += 1
        opts = self.config.tracking.correlative
        src = points[np.einsum("ij,ij->i", points, points) <= opts.max_range_m**2]
        if len(src) < 3:
            src = points
        grid = self._whole_grid(force=True)
        assert grid is not None
        lo, hi = self.map_points.min(axis=0), self.map_points.max(axis=0)
        step = 2.0 * opts.window_xy_m
        xs, ys = (
            np.arange(a + opts.window_xy_m, b + step, step) for a, b in zip(lo, hi, strict=True)
        )
        turn = 2.0 * opts.window_theta_rad
        thetas = np.arange(-np.pi + opts.window_theta_rad, np.pi, turn)
        found = [
            correlative_match(src, grid, np.array([x, y, th]), opts)
            for x in xs
            for y in ys
            for th in thetas
        ]
        found.sort(key=lambda r: -r.score)  # stable: ties keep the tiling's order
        refined = [self._refine(points, r.transform) for r in found[:GLOBAL_CANDIDATES]]
        pose, ratio, _ = max(refined, key=lambda m: m[1])  # the first on ties
        return pose, ratio, True

    def _rank(
        self, match: tuple[FloatArray, float, bool], prediction: FloatArray, weight: float | None
    ) -> float:
        if weight is None:
            return match[1]
        d = se2.between(prediction, match[0])
        dist = float(np.hypot(d[0], d[1])) + self.config.tracking.prior_m_per_rad * abs(d[2])
        return match[1] - weight * dist


#: Standard deviations [x, y, θ] of the prior on a local-SLAM localizer's first keyframe, at the
#: pose the first scan's search found: loose, the map anchors fix the frame.
ORIGIN_SIGMAS = (1.0, 1.0, 0.3)
#: Default standard deviations [m, rad] of a keyframe's anchor on the saved map
#: (``localization.anchor_sigma_xy_m`` / ``anchor_sigma_theta_rad``).
ANCHOR_SIGMAS = (0.5, 0.1)


class AnchoredLocalizer:
    """Localization as a local SLAM tied to the saved map (``localization.local_slam``; the
    pure-localization mode of Cartographer-style systems). The log runs through :class:`Slam2D`
    with the command's settings — scan-to-map tracking on its own recent keyframes, the wheel
    odometry, its loop closures — in the saved map's frame: its first keyframe starts where the
    first scan's search (or the global search) put it, and each keyframe's scan is aligned to the
    saved map by ICP from its tracked pose; where at least ``min_inlier_ratio`` of its points lie
    on the map, that pose becomes a prior factor on the keyframe's graph node (the match's
    translational information shape, ``anchor_sigmas``, the loop closures' Cauchy kernel). The
    pose graph thus keeps the local chain consistent where the saved map is out of view and
    pulls it onto the map wherever the map is in view. The keyframes live in memory only: the
    saved map is never changed. Poses are the online ones (what the robot knows at each scan).

    ``anchor_sigmas`` [m, rad] are the anchors' standard deviations (translation along the
    match's best-constrained direction, rotation): loose (:data:`ANCHOR_SIGMAS`), since every
    keyframe gets one and the saved map has its own distortions — the chain should follow the
    map's frame, not each keyframe's match of it (BENCHMARKS §3, session 14)."""

    def __init__(
        self,
        map_points: FloatArray,
        config: Slam2DConfig,
        initial_pose: FloatArray,
        global_search: bool = False,
        min_inlier_ratio: float = 0.5,
        anchor_sigmas: tuple[float, float] = ANCHOR_SIGMAS,
    ) -> None:
        self.map_points = map_points
        self.config = config
        self.min_inlier_ratio = min_inlier_ratio
        self.anchor_sigmas = anchor_sigmas
        self.global_search = global_search
        self.recent_scans = 0
        # the first scan's search: the map-only localizer's, from the initial pose or global
        self._start = MapLocalizer(map_points, config, initial_pose, global_search, 0.0, 0)
        self.target = self._start.target
        self.slam: Slam2D | None = None
        self.counters = self._start.counters
        for key in ("n_anchors", "n_anchors_rejected", "n_anchor_failures"):
            self.counters.setdefault(key, 0)

    def step(self, scan: LaserScan) -> LocalizedScan | None:
        """Localize one scan (``None``: too few beams after filtering; skipped and counted)."""
        correlative = False
        if self.slam is None:
            first = self._start.step(scan)
            if first is None:
                return None
            self.slam = Slam2D(
                self.config,
                origin=first.pose,
                origin_sigmas=np.array(ORIGIN_SIGMAS),
                anchor=self._anchor,
            )
            correlative = first.correlative
        tracked = self.slam.track(scan)
        result = self.slam.commit(tracked)
        if result.skipped:
            self.counters["n_skipped_scans"] += 1
            return None
        pose = np.asarray(result.pose, dtype=float)
        dist, _ = self.target.nearest(se2.transform_points(pose, tracked.points))
        ratio = float(np.mean(dist <= self.config.tracking.inlier_distance_m))
        correlative = correlative or bool(tracked.match.get("fallback", False))
        return LocalizedScan(pose.copy(), ratio, correlative)

    def _anchor(self, kf: int, points: FloatArray, pose: FloatArray) -> None:
        t = self.config.tracking
        icp = register(points, self.target, pose, variant=t.variant, options=t.icp)
        if not icp.success:
            self.counters["n_anchor_failures"] += 1
            return
        matched = np.asarray(icp.transform, dtype=float)
        nearest = icp.final_nearest  # the last iteration's query, when it was at the transform
        if nearest is None:
            nearest = self.target.nearest(se2.transform_points(matched, points))
        if float(np.mean(nearest[0] <= t.inlier_distance_m)) < self.min_inlier_ratio:
            self.counters["n_anchors_rejected"] += 1  # it sees mostly what the map lacks
            return
        shape = translation_shape(icp, t.min_information_ratio)
        info = np.zeros((3, 3))
        info[:2, :2] = (np.eye(2) if shape is None else shape) / self.anchor_sigmas[0] ** 2
        info[2, 2] = 1.0 / self.anchor_sigmas[1] ** 2
        assert self.slam is not None
        self.slam.graph.add_prior(kf, matched, info)
        self.counters["n_anchors"] += 1


Localizer = MapLocalizer | AnchoredLocalizer


def final_poses(loc: Localizer) -> FloatArray | None:
    """The final estimate (M, 3) of every localized scan, in the order localized: with the
    local SLAM, each scan at its keyframe's optimised pose as the graph stands now; ``None``
    for the scan-by-scan localizer, whose online poses are final."""
    if not isinstance(loc, AnchoredLocalizer) or loc.slam is None:
        return None
    return loc.slam.trajectory().poses


def localize_log(
    log: ScanLog,
    map_points: FloatArray,
    config: Slam2DConfig,
    initial_pose: FloatArray,
    global_search: bool = False,
    min_inlier_ratio: float = 0.5,
    recent_scans: int = RECENT_SCANS,
    local_slam: bool = True,
    anchor_sigmas: tuple[float, float] = ANCHOR_SIGMAS,
) -> tuple[list[LaserScan], FloatArray, Localizer, list[LocalizedScan]]:
    """Localize every scan of ``log`` on ``map_points``: the scans used, their poses (M, 3),
    the localizer (its counters) and the per-scan results. ``local_slam``: the
    :class:`AnchoredLocalizer` (``recent_scans`` unused), else the :class:`MapLocalizer`."""
    loc: Localizer
    if local_slam:
        loc = AnchoredLocalizer(
            map_points, config, initial_pose, global_search, min_inlier_ratio, anchor_sigmas
        )
    else:
        loc = MapLocalizer(
            map_points, config, initial_pose, global_search, min_inlier_ratio, recent_scans
        )
    used: list[LaserScan] = []
    results: list[LocalizedScan] = []
    for scan in log.scans:
        result = loc.step(scan)
        if result is not None:
            used.append(scan)
            results.append(result)
    poses = np.array([r.pose for r in results]).reshape(-1, 3)
    return used, poses, loc, results


def localization_metrics(results: list[LocalizedScan], loc: Localizer) -> dict[str, Any]:
    """The localization fields of ``metrics.json``."""
    ratios = np.array([r.inlier_ratio for r in results])
    out: dict[str, Any] = {
        "localization_inlier_ratio_mean": float(ratios.mean()) if len(ratios) else 0.0,
        "localization_inlier_ratio_min": float(ratios.min()) if len(ratios) else 0.0,
        "localization_poor_matches": loc.counters["n_poor_matches"],
        "localization_correlative_searches": loc.counters["n_correlative"],
        "localization_correlative_used": loc.counters["n_correlative_used"],
        "localization_global_search": bool(loc.global_search),
        "localization_prediction_kept": loc.counters["n_prediction_kept"],
        "localization_recent_scans": int(loc.recent_scans),
        "localization_local_slam": isinstance(loc, AnchoredLocalizer),
    }
    if isinstance(loc, AnchoredLocalizer):
        slam = loc.slam
        out.update(
            localization_anchors=loc.counters["n_anchors"],
            localization_anchors_rejected=loc.counters["n_anchors_rejected"],
            localization_keyframes_in_memory=0 if slam is None else len(slam.keyframes),
            localization_loop_closures=0 if slam is None else slam.counters["n_loop_closures"],
        )
    return out


def write_localization_outputs(
    out_dir: str | Path,
    trajectory: Trajectory2D,
    metrics: dict[str, Any],
    reference: Trajectory2D | None = None,
    online: Trajectory2D | None = None,
) -> dict[str, Path]:
    """Write trajectory.tum (the final poses), trajectory_online.tum (the ``online`` ones, when
    they differ), with a ``reference`` groundtruth.tum, and metrics.json into ``out_dir`` (the
    map is the saved one: no map file is written)."""
    from adaptive_slam.atomic import write_json
    from adaptive_slam.geometry.trajectory import write_tum
    from adaptive_slam.slam2d.run import groundtruth_on_trajectory

    out = Path(out_dir)
    paths = {"trajectory": out / "trajectory.tum", "metrics": out / "metrics.json"}
    write_tum(paths["trajectory"], trajectory)
    if online is not None and online is not trajectory:
        paths["online"] = out / "trajectory_online.tum"
        write_tum(paths["online"], online)
    if reference is not None:
        truth = groundtruth_on_trajectory(reference, trajectory)
        metrics["groundtruth_poses"] = len(truth)
        if len(truth):
            paths["groundtruth"] = out / "groundtruth.tum"
            write_tum(paths["groundtruth"], truth)
    write_json(paths["metrics"], metrics)
    return paths


def run_localization(
    log: ScanLog,
    map_points: FloatArray,
    config: Slam2DConfig,
    initial_pose: FloatArray,
    *,
    map_dir: str | Path = "",
    reference: Trajectory2D | None = None,
    global_search: bool = False,
    min_inlier_ratio: float = 0.5,
    recent_scans: int = RECENT_SCANS,
    local_slam: bool = True,
    anchor_sigmas: tuple[float, float] = ANCHOR_SIGMAS,
) -> tuple[Trajectory2D, dict[str, Any], Trajectory2D]:
    """Localize ``log`` on ``map_points``: its final trajectory (on the scans' time base, as the
    SLAM's: with ``local_slam`` each scan at its keyframe's optimised pose, as the graph stood
    after the last scan; else the online one), the metrics record (with ATE/RPE against
    ``reference``, of the final and ``online_*`` of the online trajectory) and the online
    trajectory (each scan's pose when it was localized)."""
    from adaptive_slam.datasets.log import scan_times
    from adaptive_slam.slam2d.run import _trajectory_metrics, resolve_odometry

    config = resolve_odometry(config, log)
    start = time.perf_counter()
    used, poses, loc, results = localize_log(
        log,
        map_points,
        config,
        initial_pose,
        global_search,
        min_inlier_ratio,
        recent_scans,
        local_slam,
        anchor_sigmas,
    )
    seconds = time.perf_counter() - start
    online = Trajectory2D(scan_times(used), poses)
    final = final_poses(loc)
    trajectory = online if final is None else Trajectory2D(online.timestamps, final)
    metrics: dict[str, Any] = {
        "log": str(log.path),
        "mode": "localize",
        "map": str(map_dir),
        "map_points": int(len(map_points)),
        "initial_pose": [float(v) for v in np.asarray(initial_pose, dtype=float)],
        "variant": config.tracking.variant,
        "use_odometry": config.tracking.use_odometry,
        "n_scans": len(log),
        "n_skipped_scans": loc.counters["n_skipped_scans"],
        "n_malformed_lines": log.n_malformed_lines,
        "seconds_total": seconds,
        "scans_per_second": len(log) / seconds if seconds > 0 else float("inf"),
        "path_length_m": trajectory.path_length_m,
        **localization_metrics(results, loc),
    }
    if reference is not None and len(trajectory) >= 3:
        metrics.update(_trajectory_metrics(reference, trajectory))
        if trajectory is not online:
            metrics.update(
                {f"online_{k}": v for k, v in _trajectory_metrics(reference, online).items()}
            )
    return trajectory, metrics, online
