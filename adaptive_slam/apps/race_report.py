"""Outputs of a localization run: per-scan CSV, trajectories, metrics and plots."""

from __future__ import annotations

import csv
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from adaptive_slam.apps.race_laps import LapRecord
from adaptive_slam.atomic import atomic_path, write_json
from adaptive_slam.geometry.trajectory3d import Trajectory3D

FloatArray = NDArray[np.float64]


def write_rows_csv(path: Path, rows: list[dict[str, Any]]) -> None:
    """Per-scan rows as CSV (union of keys, in first-seen order), written atomically."""
    keys: list[str] = []
    for row in rows:
        for k in row:
            if k not in keys:
                keys.append(k)
    with atomic_path(path) as tmp, open(tmp, "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=keys, extrasaction="ignore")
        writer.writeheader()
        writer.writerows(rows)


def lap_metrics(rows: list[dict[str, Any]], records: list[LapRecord]) -> dict[str, Any]:
    """The metrics of ``metrics.json``: failures, errors, ICP time and compute cost."""
    err = np.array([r["position_error_m"] for r in rows], dtype=float)
    icp = np.array([r.get("icp_time_ms", np.nan) for r in rows], dtype=float)
    cost = np.array([r.get("compute_cost", np.nan) for r in rows], dtype=float)
    finite = np.isfinite(icp)
    return {
        "laps": len(records),
        "failed_laps": int(sum(r.failed for r in records)),
        "n_scans": len(rows),
        "max_position_error_m": float(np.max(err)) if len(err) else None,
        "mean_position_error_m": float(np.mean(err)) if len(err) else None,
        "icp_time_ms_mean": float(np.mean(icp[finite])) if finite.any() else None,
        "icp_time_ms_p95": float(np.percentile(icp[finite], 95)) if finite.any() else None,
        "compute_cost_mean": float(np.nanmean(cost)) if np.isfinite(cost).any() else None,
        "per_lap": [
            {
                "lap": r.lap,
                "failed": r.failed,
                "first_failure_m": r.first_failure_m,
                "n_scans": r.n_scans,
                "max_position_error_m": r.max_error_m,
                "mean_position_error_m": r.mean_error_m,
            }
            for r in records
        ],
    }


def write_trajectories(out: Path, times: FloatArray, poses: FloatArray) -> None:
    """Estimated trajectory (processed scans only) as ``trajectory.tum`` / ``trajectory.kitti``."""
    ok = np.isfinite(poses).all(axis=(1, 2))
    traj = Trajectory3D(times[ok], poses[ok])
    traj.write_tum(out / "trajectory.tum")
    traj.write_kitti(out / "trajectory.kitti")


def write_plots(out: Path, rows: list[dict[str, Any]], track_xy: FloatArray) -> list[Path]:
    """PNG plots: position error along the track, the six constrainability components along the
    track and over a track map, ICP time per scan."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if not rows:
        return []
    dist = np.array([r["distance_m"] for r in rows])
    lap = np.array([r["lap"] for r in rows])
    err = np.array([r["position_error_m"] for r in rows])
    written = []

    fig, ax = plt.subplots(figsize=(9, 3.5))
    for k in np.unique(lap):
        m = lap == k
        ax.plot(dist[m], err[m], lw=0.8, label=f"lap {k}")
    ax.axhline(3.0, color="r", ls="--", lw=0.8, label="failure (3 m)")
    ax.set(xlabel="distance along lap [m]", ylabel="position error [m]", yscale="log")
    ax.legend(fontsize=7, ncol=4)
    fig.tight_layout()
    written.append(_save(fig, out / "position_error.png"))

    cols = [f"constrainability_{k}" for k in range(6)]
    if cols[0] in rows[0]:
        c = np.array([[r.get(k, np.nan) for k in cols] for r in rows])
        names = ["θx", "θy", "θz", "x", "y", "z"]
        fig, axes = plt.subplots(1, 2, figsize=(12, 4.5), gridspec_kw={"width_ratios": [2, 1]})
        first = lap == lap.min()
        for k in range(6):
            axes[0].plot(dist[first], c[first, k], lw=0.7, label=f"c {names[k]}")
        axes[0].set(xlabel="distance along lap [m]", ylabel="score", ylim=(0, 1.05))
        axes[0].legend(fontsize=7, ncol=6)
        xy = np.array([[r["x"], r["y"]] for r in rows])
        axes[1].plot(track_xy[:, 0], track_xy[:, 1], color="0.75", lw=0.8, zorder=1)
        weak = np.min(c[:, 3:5], axis=1)
        sc = axes[1].scatter(
            xy[first, 0], xy[first, 1], c=weak[first], s=3, cmap="viridis", vmin=0, vmax=1
        )
        fig.colorbar(sc, ax=axes[1], label="min(c x, c y)")
        axes[1].set(aspect="equal", title="weakest horizontal translation score")
        fig.tight_layout()
        written.append(_save(fig, out / "constrainability.png"))

    icp = np.array([r.get("icp_time_ms", np.nan) for r in rows])
    cost = np.array([r.get("compute_cost", np.nan) for r in rows])
    fig, ax = plt.subplots(figsize=(9, 3.5))
    ax.plot(icp, lw=0.6, label="ICP wall time [ms]")
    ax.plot(cost, lw=0.6, label="compute cost [model ms]")
    ax.set(xlabel="scan", ylabel="ms")
    ax.legend(fontsize=8)
    fig.tight_layout()
    written.append(_save(fig, out / "icp_time.png"))
    from adaptive_slam.apps.race_lap_figures import write_lap_reports

    written.extend(write_lap_reports(out, rows))
    return written


def _save(fig: Any, path: Path) -> Path:
    import matplotlib.pyplot as plt

    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
    return path


def write_metrics(out: Path, metrics: dict[str, Any]) -> None:
    """``metrics.json`` (atomic)."""
    write_json(out / "metrics.json", metrics)
