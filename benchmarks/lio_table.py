"""Benchmark: the LIO baseline table (issue 16 C) on LiDAR-inertial drives.

On every drive given (a folder ``read_lio_sequence`` reads: ``adaptive-slam simulate-drive``'s
output or a KITTI raw drive) it runs

* **kiss-icp** through its own Python pipeline API (``kiss_icp.kiss_icp.KissICP`` with
  ``kiss_icp.config.load_config(None)``: its defaults, de-skewing on);
* **genz-icp** (PyPI ``genz-icp``) through its own API (``genz_icp.genz_icp.GenZICP`` with the
  package's pre-tuned ``kitti.yaml`` loaded by ``genz_icp.config.load_config``, de-skewing
  switched on since the drives have per-point times);
* **ours: heuristic LIO** and **ours: LiDAR-only** through ``adaptive-slam lio --data DIR --out
  DIR`` (the LIO back-end's command; LiDAR-only with its ``--lidar-only`` / ``--no-imu`` flag)
  when that command exists — otherwise the row says "not available";

and prints one table: ATE_T [m] and [% of the path], ATE_R [deg] (evo, SE(3) Umeyama; and after
evo's ``align_origin``, which stays defined where a nearly straight path leaves the Umeyama
rotation about the road free — see ``metrics.se3_errors``; the drive's cross-path spread is
printed under the table), RPE over
1 s (10 sweeps) in m and deg, keyframes and loop closures (ours), and scans/s of the odometry
loop (points already in memory; the scan reading not counted).

Both peers get each sweep's per-point times as the sweep fraction in [0, 1) (``times /
sweep_period``; a constant would abort kiss-icp). Their poses refer to different instants of the
sweep: kiss-icp de-skews to the sweep's end (its preprocessor maps the latest point time to 1),
genz-icp to its middle (0.5, KISS-ICP 0.x style); each is compared with the ground truth
interpolated at that instant (``interpolate_poses``), so neither pays for a 0.05–0.1 s shift.
The peers' poses are in the frame of their first sweep; SE(3) alignment removes that.

Usage::

    python benchmarks/lio_table.py --drives outputs/drives/04 outputs/drives/00 \\
        [--frames N] [--methods kiss-icp genz-icp ours-lio ours-lidar ours-lio-joint \\
        mt-imu mt-imu-kf mt-full] [--controller CKPT] [--loop-threshold TAU] [--json FILE]

(``ours-lio-joint``: the LIO with its IMU factors in the keyframe graph, the first design; not
run unless named. ``mt-*``: the multitask controller of ``--controller`` — a checkpoint of
``adaptive-slam train experiment=multitask_lio`` — with the paper's Table II rows: + IMU head, +
IMU + keyframe heads, full; ``ours-lio`` is its "Base" row, the heuristic back-end. Their extra
columns: compute per scan (the whole LIO step, the controller's forward passes included) and
the accelerometer-bias RMSE against the simulator's truth of the back-end's estimate and of the
IMU head's smoothed one.)
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from adaptive_slam.datasets.lio_sequence import LioSequence, interpolate_poses, read_lio_sequence
from adaptive_slam.errors import AdaptiveSlamError
from adaptive_slam.geometry.trajectory3d import read_tum3d
from adaptive_slam.metrics.se3_errors import se3_errors

METHODS = (
    "kiss-icp",
    "genz-icp",
    "ours-lio",
    "ours-lidar",
    "ours-lio-joint",
    "mt-imu",
    "mt-imu-kf",
    "mt-full",
)
LABELS = {
    "kiss-icp": "kiss-icp",
    "genz-icp": "genz-icp",
    "ours-lio": "ours: heuristic LIO",
    "ours-lidar": "ours: LiDAR-only",
    "ours-lio-joint": "ours: heuristic LIO, one graph (--imu-graph joint)",
    "mt-imu": "multitask: + IMU head",
    "mt-imu-kf": "multitask: + IMU + keyframe heads",
    "mt-full": "multitask: full (IMU + keyframe + loop heads)",
}
#: The multitask controller's rows: ``adaptive-slam lio --controller CKPT --heads ROW``.
CONTROLLER_ROWS = {"mt-imu": "imu", "mt-imu-kf": "imu_kf", "mt-full": "full"}
LIDAR_ONLY_FLAGS = ("--lidar-only", "--no-imu")


def _odometry(
    seq: LioSequence, n: int, register: Callable[[np.ndarray, np.ndarray], np.ndarray]
) -> tuple[np.ndarray, float, np.ndarray]:
    """Poses (n, 4, 4) from ``register(points, fractions)``, the loop's scans/s and each
    sweep's latest point time [s since its start]."""
    poses = np.empty((n, 4, 4))
    latest = np.empty(n)
    busy = 0.0
    for i in range(n):
        scan = seq.scan(i)
        assert scan.times is not None
        latest[i] = scan.times.max()
        frac = np.clip(scan.times / seq.sweep_period_s, 0.0, 1.0)
        started = time.perf_counter()
        poses[i] = register(scan.points, frac)
        busy += time.perf_counter() - started
    return poses, n / busy, latest


def run_kiss(seq: LioSequence, n: int) -> dict[str, Any]:
    from kiss_icp.config import load_config
    from kiss_icp.kiss_icp import KissICP

    odom = KissICP(load_config(None))

    def register(points: np.ndarray, frac: np.ndarray) -> np.ndarray:
        odom.register_frame(points, frac)
        return np.asarray(odom.last_pose)

    poses, rate, latest = _odometry(seq, n, register)
    # the preprocessor de-skews every point to the latest point time (normalised to 1)
    return {"poses": poses, "times": seq.stamps[:n] + latest, "scans_per_s": rate}


def run_genz(seq: LioSequence, n: int) -> dict[str, Any]:
    from genz_icp.config import load_config
    from genz_icp.genz_icp import GenZICP

    config = load_config(Path("kitti.yaml"))  # the package's pre-tuned KITTI parameters
    config.data.deskew = True
    odom = GenZICP(config)

    def register(points: np.ndarray, frac: np.ndarray) -> np.ndarray:
        odom.register_frame(points, frac)
        return np.asarray(odom.last_pose)

    poses, rate, _ = _odometry(seq, n, register)
    # de-skewed to the sweep's middle (mid_pose_timestamp 0.5 of the normalised times)
    return {
        "poses": poses,
        "times": seq.stamps[:n] + 0.5 * seq.sweep_period_s,
        "scans_per_s": rate,
    }


def _lio_help() -> str | None:
    """``adaptive-slam lio --help``'s text, or None when the command does not exist."""
    exe = Path(sys.executable).with_name("adaptive-slam")
    try:
        done = subprocess.run(
            [str(exe), "lio", "--help"], capture_output=True, text=True, timeout=120
        )
    except (OSError, subprocess.TimeoutExpired):
        return None
    return done.stdout if done.returncode == 0 else None


def run_ours(
    seq: LioSequence,
    n: int,
    lidar_only: bool,
    help_text: str | None,
    extra: list[str] | None = None,
) -> dict[str, Any]:
    """The back-end's ``adaptive-slam lio`` on the drive; its trajectory.tum evaluated here as
    the peers are, its metrics.json's keyframes / loops reported."""
    if help_text is None:
        return {"unavailable": "adaptive-slam lio does not exist yet"}
    flags: list[str] = list(extra or [])
    if lidar_only:
        flag = next((f for f in LIDAR_ONLY_FLAGS if f in help_text), None)
        if flag is None:
            return {"unavailable": f"adaptive-slam lio has none of {' / '.join(LIDAR_ONLY_FLAGS)}"}
        flags.append(flag)
    if n < len(seq):
        if "--frames" not in help_text:
            return {"unavailable": "adaptive-slam lio has no --frames to stop at --frames"}
        flags += ["--frames", str(n)]
    exe = Path(sys.executable).with_name("adaptive-slam")
    out = Path(tempfile.mkdtemp(prefix="lio_table."))
    try:
        cmd = [str(exe), "lio", "--data", str(seq.path), "--out", str(out / "run"), *flags]
        done = subprocess.run(cmd, capture_output=True, text=True)
        if done.returncode != 0:
            tail = (done.stderr or done.stdout).strip().splitlines()[-1:] or ["?"]
            return {"unavailable": f"lio exit {done.returncode}: {tail[0][:120]}"}
        metrics = json.loads((out / "run" / "metrics.json").read_text())
        traj = read_tum3d(out / "run" / "trajectory.tum")
        return {
            "poses": traj.poses,
            "times": traj.times,
            "scans_per_s": metrics.get("scans_per_s"),
            "keyframes": metrics.get("keyframes"),
            # accepted / attempted loop closures
            "loops": f"{metrics.get('loops_accepted', '?')}/{metrics.get('loop_attempts', '?')}",
            "bias_rmse_backend": metrics.get("bias_rmse_backend"),
            "bias_rmse_head": metrics.get("bias_rmse_head"),
            "controller": metrics.get("controller"),
            "their_metrics": {k: v for k, v in metrics.items() if isinstance(v, (int, float))},
        }
    finally:
        shutil.rmtree(out, ignore_errors=True)


def evaluate(seq: LioSequence, result: dict[str, Any]) -> dict[str, Any]:
    """The errors of a run against the drive's ground truth at the run's own pose times."""
    assert seq.groundtruth is not None
    times = np.asarray(result["times"], dtype=np.float64)
    ref = interpolate_poses(seq.stamps, seq.groundtruth, times)
    return se3_errors(ref, result["poses"], times)


def _fmt(value: Any, digits: int) -> str:
    if value is None:
        return "–"
    if isinstance(value, float):
        return f"{value:.{digits}f}"
    return str(value)


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--drives", nargs="+", required=True, metavar="DIR")
    parser.add_argument("--frames", type=int, help="only the first N sweeps of each drive")
    parser.add_argument("--methods", nargs="+", choices=METHODS, default=list(METHODS[:4]))
    parser.add_argument("--json", help="also write every figure to this JSON file")
    parser.add_argument(
        "--controller",
        metavar="CKPT",
        help="the multitask controller's checkpoint for the mt-* rows (adaptive-slam train "
        "experiment=multitask_lio: <run dir>/checkpoints/last)",
    )
    parser.add_argument("--loop-threshold", type=float, metavar="TAU", help="τ for the mt-* rows")
    args = parser.parse_args()
    if set(CONTROLLER_ROWS) & set(args.methods) and not args.controller:
        print("lio_table: error: --methods mt-*: give --controller CKPT", file=sys.stderr)
        return 2
    try:
        drives = [read_lio_sequence(d) for d in args.drives]  # every input checked first
    except AdaptiveSlamError as exc:
        print(f"lio_table: error: {exc}", file=sys.stderr)
        return 2
    for seq in drives:
        if seq.groundtruth is None:
            print(f"lio_table: error: {seq.path}: no ground truth (poses.txt)", file=sys.stderr)
            return 2
    if args.frames is not None and args.frames < 3:
        print(f"lio_table: error: --frames: {args.frames} must be >= 3", file=sys.stderr)
        return 2
    ours = {"ours-lio", "ours-lidar", "ours-lio-joint", *CONTROLLER_ROWS}
    help_text = _lio_help() if ours & set(args.methods) else None
    rows: list[dict[str, Any]] = []
    header = (
        "| drive | method | sweeps | path [m] | ATE_T [m] | ATE_T [%] | ATE_R [deg] "
        "| ATE_R origin [deg] | RPE_T 1 s [m] | RPE_R 1 s [deg] | keyframes | loops | scans/s "
        "| ms/scan | bias RMSE acc back-end / head [m/s²] |"
    )
    print(header)
    print("|---" * 15 + "|")
    for seq in drives:
        n = len(seq) if args.frames is None else min(args.frames, len(seq))
        for method in args.methods:
            if method == "kiss-icp":
                result = run_kiss(seq, n)
            elif method == "genz-icp":
                result = run_genz(seq, n)
            else:
                extra = ["--imu-graph", "joint"] if method == "ours-lio-joint" else []
                if method in CONTROLLER_ROWS:
                    extra = ["--controller", args.controller, "--heads", CONTROLLER_ROWS[method]]
                    if args.loop_threshold is not None:
                        extra += ["--loop-threshold", str(args.loop_threshold)]
                result = run_ours(seq, n, method == "ours-lidar", help_text, extra)
            row: dict[str, Any] = {"drive": str(seq.path), "method": LABELS[method], "sweeps": n}
            if "unavailable" in result:
                row["note"] = result["unavailable"]
                cells = [seq.name, LABELS[method], str(n), "–", f"not available ({row['note']})"]
                print("| " + " | ".join(cells + ["–"] * 10) + " |", flush=True)
            else:
                row.update(evaluate(seq, result))
                for key in (
                    "scans_per_s",
                    "keyframes",
                    "loops",
                    "bias_rmse_backend",
                    "bias_rmse_head",
                    "controller",
                    "their_metrics",
                ):
                    row[key] = result.get(key)
                rate = row["scans_per_s"]
                bias = "–"
                if row.get("bias_rmse_backend"):
                    head = row.get("bias_rmse_head") or {}
                    bias = f"{row['bias_rmse_backend']['acc']:.4f} / " + (
                        f"{head['acc']:.4f}" if head else "–"
                    )
                print(
                    f"| {seq.name} | {LABELS[method]} | {n} | {row['path_length_m']:.0f} "
                    f"| {row['ATE_T_m']:.3f} | {row['ATE_T_percent']:.2f} "
                    f"| {row['ATE_R_deg']:.3f} | {row['ATE_R_origin_deg']:.3f} "
                    f"| {row['RPE_T_m']:.3f} | {row['RPE_R_deg']:.3f} "
                    f"| {_fmt(row['keyframes'], 0)} | {_fmt(row['loops'], 0)} "
                    f"| {_fmt(row['scans_per_s'], 1)} "
                    f"| {_fmt(1e3 / rate if rate else None, 1)} | {bias} |",
                    flush=True,
                )
            rows.append(row)
    spreads = {r["drive"]: r["spread_m"] for r in rows if "spread_m" in r}
    for drive, spread in spreads.items():
        print(
            f"{drive}: ground truth RMS spread along its principal axes "
            f"{spread[0]:.2f} / {spread[1]:.2f} / {spread[2]:.2f} m"
        )
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
