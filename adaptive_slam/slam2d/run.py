"""Run the 2D SLAM over a scan log and write its outputs: ``trajectory.tum``, ``map.png``,
``map.npy``, the occupancy grid ``map.pgm`` + ``map.yaml`` (:mod:`.occupancy`) and
``metrics.json`` (every file written atomically), plus ``groundtruth.tum`` when a reference
trajectory is given."""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from adaptive_slam.atomic import atomic_path, write_json
from adaptive_slam.datasets import Relations, ScanLog
from adaptive_slam.datasets.log import on_scan_clock, scan_times
from adaptive_slam.geometry import se2
from adaptive_slam.geometry.trajectory import Trajectory2D, write_tum
from adaptive_slam.metrics import ate, relations_from_trajectory, relations_metric, rpe
from adaptive_slam.slam2d.config import Slam2DConfig
from adaptive_slam.slam2d.diagnostics import loop_diagnostics, reference_at
from adaptive_slam.slam2d.filters import scan_to_points
from adaptive_slam.slam2d.occupancy import build_grid, grid_metrics, write_map
from adaptive_slam.slam2d.slam import Slam2D
from adaptive_slam.slam2d.viewer import SlamViewer


@dataclass
class Slam2DRun:
    """Result of :func:`run_slam2d`: the SLAM object, its trajectory and the metrics record."""

    slam: Slam2D
    trajectory: Trajectory2D
    metrics: dict[str, Any]


def _progress(enabled: bool) -> Any:
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeRemainingColumn

    return Progress(
        "[progress.description]{task.description}",
        BarColumn(),
        MofNCompleteColumn(),
        TimeRemainingColumn(),
        disable=not enabled,
        transient=True,
    )


def resolve_odometry(config: Slam2DConfig, log: ScanLog) -> Slam2DConfig:
    """``config`` with ``tracking.use_odometry=None`` decided: on when a scan of ``log`` carries
    odometry (a raw CARMEN log, a ROS 2 bag with an odometry topic, the simulated logs)."""
    if config.tracking.use_odometry is not None:
        return config
    has = any(scan.odometry is not None for scan in log.scans)
    return replace(config, tracking=replace(config.tracking, use_odometry=has))


def run_slam2d(
    log: ScanLog,
    config: Slam2DConfig,
    *,
    reference: Trajectory2D | None = None,
    relations: Relations | None = None,
    relations_time_offset_s: float = 0.0,
    relations_time_tolerance_s: float = 1e-3,
    viewer: SlamViewer | None = None,
    progress: bool = True,
) -> Slam2DRun:
    """Process every scan of ``log``; evaluate against ``reference`` / ``relations`` if given.

    A relations file is matched on the scans' own timestamps (less ``relations_time_offset_s``
    from the relations' times, within ``relations_time_tolerance_s``), even where the log's time
    base falls back to scan indices: the relations were recorded on the raw log's clock.
    ``tracking.use_odometry=None`` is decided by :func:`resolve_odometry`."""
    config = resolve_odometry(config, log)
    slam = Slam2D(config)
    processed = []
    start = time.perf_counter()
    with _progress(progress) as bar:
        task = bar.add_task(f"slam2d {log.path.name}", total=len(log))
        for n, scan in enumerate(log.scans):
            result = slam.step(scan)
            if not result.skipped:
                processed.append(scan)
            if viewer is not None and viewer.wants(n):  # decimated: most scans draw nothing
                points, _ = scan_to_points(scan, config.scan_filter)
                viewer.update(slam, points, result.pose, n)
            bar.advance(task)
    seconds = time.perf_counter() - start
    est = slam.trajectory()
    trajectory = Trajectory2D(scan_times(processed), est.poses) if processed else est
    c = slam.counters
    metrics: dict[str, Any] = {
        "log": str(log.path),
        "mode": config.tracking.mode,
        "variant": config.tracking.variant,
        "loop_closure": config.loop_closure_enabled,
        "n_scans": len(log),
        "n_skipped_scans": c["n_skipped_scans"],
        "n_invalid_beams": c["n_invalid_beams"],
        "n_out_of_range_beams": c["n_out_of_range_beams"],
        "n_low_quality_beams": c["n_low_quality_beams"],
        "n_malformed_lines": log.n_malformed_lines,
        "n_keyframes": len(slam.keyframes),
        "n_fallbacks": c["n_fallbacks"],
        "n_loop_attempts": c["n_loop_attempts"],
        "n_loop_closures": c["n_loop_closures"],
        "n_revisions": c["n_revisions"],
        "n_loop_ambiguous": c["n_loop_ambiguous"],
        "use_odometry": config.tracking.use_odometry,
        "n_wheel_edges": c["n_wheel_edges"],
        "n_wheel_slips": c["n_wheel_slips"],
        "n_scans_out_of_order": log.n_scans_out_of_order,
        "n_odometry_readings": log.n_odometry_readings,
        "n_odometry_out_of_order": log.n_odometry_out_of_order,
        "n_odometry_interpolated": log.n_odometry_interpolated,
        "seconds_total": seconds,
        "scans_per_second": len(log) / seconds if seconds > 0 else float("inf"),
        "path_length_m": trajectory.path_length_m,
    }
    if reference is not None and len(trajectory) >= 3:
        metrics.update(_trajectory_metrics(reference, trajectory))
        by_scan = {scan.index: t for scan, t in zip(processed, trajectory.timestamps, strict=True)}
        metrics.update(_loop_fields(slam, by_scan, reference))
    if relations is not None:
        rel = relations_metric(
            on_scan_clock(processed, trajectory.poses),
            relations.t1 - relations_time_offset_s,
            relations.t2 - relations_time_offset_s,
            relations.delta,
            time_tolerance_s=relations_time_tolerance_s,
        )
        metrics.update(_relations_fields(rel.to_dict(), "relations file"))
    elif reference is not None and len(trajectory) >= 3:
        derived = relations_from_trajectory(reference)
        rel = relations_metric(trajectory, derived.t1, derived.t2, derived.delta)
        metrics.update(_relations_fields(rel.to_dict(), "reference, consecutive scans"))
    return Slam2DRun(slam, trajectory, metrics)


def _trajectory_metrics(reference: Trajectory2D, estimate: Trajectory2D) -> dict[str, float]:
    a = ate(reference, estimate, align=True)
    r = rpe(reference, estimate, delta=1, delta_unit="frames", outlier_m=0.3, outlier_deg=3.0)
    return {
        "ate_rmse_m": a.rmse_m,
        "ate_mean_m": a.mean_m,
        "ate_max_m": a.max_m,
        "ate_n_pairs": a.n_pairs,
        "rpe_trans_rmse_m": r.trans_rmse_m,
        "rpe_rot_rmse_deg": r.rot_rmse_deg,
        # consecutive steps off by more than 0.3 m or 3°: the tracker's wrong decisions
        "rpe_bad_steps": r.n_outliers,
    }


def _loop_fields(
    slam: Slam2D, time_of_scan: dict[int, float], reference: Trajectory2D
) -> dict[str, Any]:
    """Wrong loop closures and revisits beyond the search radius (:mod:`.diagnostics`)."""
    scans = np.array([kf.scan_index for kf in slam.keyframes], dtype=np.int64)
    times = np.array([time_of_scan.get(int(i), np.nan) for i in scans])
    kf_ref, _ = reference_at(reference, times)
    lc = slam.config.loop_closure
    diag = loop_diagnostics(
        slam.graph.loops,
        slam.graph.poses,
        kf_ref,
        scans,
        min_separation=lc.min_separation_keyframes,
        search_radius_m=lc.search_radius_m,
    )
    return diag.to_metrics()


def _relations_fields(values: dict[str, float], source: str) -> dict[str, Any]:
    out: dict[str, Any] = {f"relations_{k}": v for k, v in values.items()}
    out["relations_source"] = source
    return out


def write_outputs(
    run: Slam2DRun, out_dir: str | Path, reference: Trajectory2D | None = None
) -> dict[str, Path]:
    """Write trajectory.tum, map.npy, map.png, map.pgm + map.yaml (the occupancy grid of every
    keyframe's beams at its final pose) and metrics.json into ``out_dir``, and with a
    ``reference`` groundtruth.tum (see :func:`groundtruth_on_trajectory`)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = {
        "trajectory": out / "trajectory.tum",
        "map_npy": out / "map.npy",
        "map_png": out / "map.png",
        "map_pgm": out / "map.pgm",
        "map_yaml": out / "map.yaml",
        "metrics": out / "metrics.json",
    }
    write_tum(paths["trajectory"], run.trajectory)
    if reference is not None:
        truth = groundtruth_on_trajectory(reference, run.trajectory)
        run.metrics["groundtruth_poses"] = len(truth)
        if len(truth):
            paths["groundtruth"] = out / "groundtruth.tum"
            write_tum(paths["groundtruth"], truth)
    slam = run.slam
    grid = build_grid(slam.graph.poses, [kf.points for kf in slam.keyframes], slam.config.grid)
    write_map(grid, slam.config.grid, paths["map_pgm"], paths["map_yaml"])
    run.metrics.update(grid_metrics(grid, slam.config.grid))
    map_points = run.slam.global_map()
    with atomic_path(paths["map_npy"]) as tmp, open(tmp, "wb") as handle:
        np.save(handle, map_points)
    viewer = SlamViewer(interactive=False)
    try:
        ref = None
        if reference is not None and len(reference) and len(run.trajectory):
            # drawn in the estimate's frame: the two first poses made to coincide
            anchor = se2.compose(run.trajectory.poses[0], se2.inverse(reference.poses[0]))
            ref = se2.compose_many(np.repeat(anchor[None], len(reference), 0), reference.poses)
        viewer.draw(map_points, run.trajectory.poses, reference=ref)
        viewer.ax.set_title(
            f"{Path(run.metrics['log']).name}: {run.metrics['mode']}, {len(map_points)} map points"
        )
        viewer.save(paths["map_png"])
    finally:
        viewer.close()
    run.metrics["map_points"] = int(len(map_points))
    write_json(paths["metrics"], run.metrics)
    return paths


#: A trajectory pose takes the reference pose nearest in time within this (evo's default
#: ``max_diff`` for associating two TUM files).
GROUNDTRUTH_MAX_TIME_DIFF_S = 0.01


def groundtruth_on_trajectory(
    reference: Trajectory2D,
    trajectory: Trajectory2D,
    max_time_diff_s: float = GROUNDTRUTH_MAX_TIME_DIFF_S,
) -> Trajectory2D:
    """The reference on the trajectory's own timestamps: for every trajectory pose that has a
    reference pose within ``max_time_diff_s``, that (nearest) reference pose, unchanged (its
    own frame, no interpolation), stamped with the trajectory's timestamp; trajectory poses
    without one are left out. Written as ``groundtruth.tum``, so that ``evo_ape tum
    groundtruth.tum trajectory.tum`` associates every pose exactly (``-a`` aligns the frames:
    the SLAM's frame is its first scan's)."""
    if not len(reference) or not len(trajectory):
        return Trajectory2D(np.zeros(0), np.zeros((0, 3)))
    poses, valid = reference_at(reference, trajectory.timestamps, max_time_diff_s)
    return Trajectory2D(trajectory.timestamps[valid], poses[valid])
