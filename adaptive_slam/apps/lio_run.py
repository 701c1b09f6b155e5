"""``adaptive-slam lio``: the LiDAR-inertial SLAM over one sequence folder, evaluated and written
as one output set.

``run_lio_command`` reads and checks every input before any work (the sequence through
``datasets.lio_sequence.read_lio_sequence``, the reference, ``frames``), runs
``lio.slam.LioSlam`` over the sweeps, evaluates against the reference when there is one
(``--reference`` or the sequence's own ground truth) and writes, into a staging folder moved into
place together (``atomic.OutputSet``): ``trajectory.tum``, ``trajectory.kitti`` (every sweep's
pose at its start stamp), ``groundtruth.tum`` (with a reference, at the same stamps),
``map.ply`` (the keyframes' registration clouds at their optimised poses, Open3D),
``keyframes.csv`` (optimised pose, velocity and biases of each keyframe), ``decisions.csv`` (one
row per keyframe / loop decision with every input and, for loops, the verification's outcome)
and ``metrics.json`` (last).

A loop is counted **wrong** (evaluation only, the pipeline never sees the reference) when its
constraint differs from the reference's relative pose between the two keyframes by more than
``WRONG_LOOP_M`` or ``WRONG_LOOP_DEG``.
"""

from __future__ import annotations

import csv
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from adaptive_slam.atomic import OutputSet
from adaptive_slam.errors import ConfigError, InputFormatError
from adaptive_slam.geometry import se3
from adaptive_slam.geometry.trajectory3d import Trajectory3D, read_kitti_poses, read_tum3d
from adaptive_slam.lidar.features import FeatureConfig
from adaptive_slam.lio.slam import LioConfig, LioSlam

FloatArray = NDArray[np.float64]

#: A loop constraint this far (m / deg) from the reference's relative pose is a wrong loop.
WRONG_LOOP_M = 1.0
WRONG_LOOP_DEG = 5.0
#: RPE pairs 1 s apart (10 sweeps), as the LIO table reports them.
RPE_DELTA_FRAMES = 10


@dataclass
class LioRun:
    """A finished run: the pipeline, the sweep stamps and poses, the reference poses at those
    stamps (``None`` without one), the metrics."""

    slam: LioSlam
    stamps: FloatArray
    poses: FloatArray
    reference: FloatArray | None
    metrics: dict[str, Any]


def load_reference(path: Path, stamps: FloatArray) -> FloatArray:
    """Reference poses (K, 4, 4) at the sweep ``stamps``: a TUM file (``.tum`` / ``.txt`` with 8
    columns, interpolated to the stamps) or KITTI poses (12 columns, one per sweep; 13 with a
    leading time, interpolated)."""
    from adaptive_slam.datasets.lio_sequence import interpolate_poses
    from adaptive_slam.geometry.trajectory import load_numeric_rows

    if not path.is_file():
        raise InputFormatError(path, None, "reference file not found")
    width = load_numeric_rows(path, (8, 12, 13), "reference poses").shape[1]
    if width == 8:
        traj = read_tum3d(path)
    elif width == 12:
        traj = read_kitti_poses(path)
        if len(traj) < len(stamps):
            raise InputFormatError(path, None, f"{len(traj)} poses for {len(stamps)} sweeps")
        return traj.poses[: len(stamps)]
    else:
        traj = read_kitti_poses(path)
    inside = (stamps >= traj.times[0] - 0.05) & (stamps <= traj.times[-1] + 0.05)
    if not inside.all():
        raise InputFormatError(
            path,
            None,
            f"reference covers t in [{traj.times[0]:.3f}, {traj.times[-1]:.3f}] s, the sweeps "
            f"[{stamps[0]:.3f}, {stamps[-1]:.3f}] s",
        )
    return interpolate_poses(traj.times, traj.poses, stamps)


def _loop_errors(slam: LioSlam, reference: FloatArray) -> list[tuple[float, float]]:
    """Translation (m) and rotation (deg) error of each attempted loop's constraint."""
    out = []
    for lp in slam.loops:
        a, b = reference[slam.kf_sweep[lp.match]], reference[slam.kf_sweep[lp.query]]
        truth = se3.between(a, b)
        out.append(
            (
                se3.translation_error(truth, lp.relative),
                float(np.degrees(se3.rotation_error_rad(truth, lp.relative))),
            )
        )
    return out


def evaluate(
    slam: LioSlam,
    stamps: FloatArray,
    poses: FloatArray,
    reference: FloatArray | None,
    wall_s: float,
    n_read_s: float,
) -> dict[str, Any]:
    """metrics.json's content (see the module docstring)."""
    from adaptive_slam.metrics.se3_errors import se3_errors

    hook = np.asarray(slam.log.hook_ms) if slam.log.hook_ms else np.zeros(1)
    n = len(stamps)
    metrics: dict[str, Any] = {
        "sweeps": n,
        "use_imu": slam.cfg.use_imu,
        "imu_graph": slam.cfg.imu_graph if slam.cfg.use_imu else None,
        "features": "points" if slam.cfg.features is None else "loam",
        "keyframes": len(slam.kf_poses),
        "imu_init_method": slam.init_method,
        "imu_init_gravity_mps2": slam.init_gravity_mps2 if slam.imu_ready else None,
        "loop_attempts": len(slam.loops),
        "loops_accepted": sum(lp.accepted for lp in slam.loops),
        "scans_per_s": n / max(wall_s, 1e-9),
        "scans_per_s_with_reading": n / max(wall_s + n_read_s, 1e-9),
        "hook_ms_median": float(np.median(hook)),
        "hook_ms_p99": float(np.percentile(hook, 99)),
        "hook_ms_max": float(hook.max()),
        "registration_inlier_ratio_mean": float(np.mean([s.inlier_ratio for s in slam.sweeps])),
        "stage_ms_per_sweep": {k: v / n for k, v in slam.stage_ms.items()},
    }
    if reference is not None:
        metrics.update(se3_errors(reference, poses, stamps, rpe_delta_frames=RPE_DELTA_FRAMES))
        errs = _loop_errors(slam, reference)
        wrong = [
            lp.accepted and (e[0] > WRONG_LOOP_M or e[1] > WRONG_LOOP_DEG)
            for lp, e in zip(slam.loops, errs, strict=True)
        ]
        metrics["loops_wrong"] = int(sum(wrong))
        metrics["wrong_loop_rule"] = (
            f"constraint error > {WRONG_LOOP_M} m or > {WRONG_LOOP_DEG} deg"
        )
    return metrics


def run_lio(
    data: str | Path,
    *,
    reference: str | Path | None = None,
    use_imu: bool = True,
    frames: int | None = None,
    config: LioConfig | None = None,
    imu_graph: str = "separate",
    loam_features: bool = False,
    controller: str | Path | None = None,
    heads: str = "full",
    loop_threshold: float | None = None,
    calibrate: bool = False,
) -> LioRun:
    """Check the inputs, run the pipeline over the first ``frames`` sweeps (all when
    ``None``) and evaluate (see the module docstring). ``controller``: a checkpoint directory of
    ``adaptive-slam train experiment=multitask_lio`` whose heads take the decisions by the
    paper's deployment rules (``lio.gate``); ``heads`` which act
    (``apps.lio_controller.HEAD_ROWS``: the ablation rows), ``loop_threshold`` τ (default:
    the checkpoint's gate setting);
    ``calibrate``: verify every loop candidate's best stream and write the calibrated τ
    (``lio.gate.calibrate_loop_threshold``) into the metrics — run it on the tuning sequence and
    deploy with that τ frozen."""
    from adaptive_slam.apps.lio_controller import load_controller
    from adaptive_slam.datasets.lio_sequence import read_lio_sequence

    gate = None
    if controller is None and (loop_threshold is not None or calibrate or heads != "full"):
        raise ConfigError(
            "--heads / --loop-threshold / --calibrate-loop-threshold need --controller CKPT"
        )
    if controller is not None:
        # checked even for --heads none, which then runs the heuristic back-end alone
        gate = load_controller(controller, heads, loop_threshold)
        if heads == "none":
            gate = None
    seq = read_lio_sequence(data)
    n = len(seq)
    if frames is not None:
        if frames < 2 or frames > n:
            raise ConfigError(
                f"--frames {frames}: use a number from 2 to {n} (the sweeps in {seq.path})"
            )
        n = frames
    stamps = np.asarray(seq.stamps[:n], float)
    ref = None
    if reference is not None:
        ref = load_reference(Path(reference), stamps)
    elif seq.groundtruth is not None:
        ref = np.asarray(seq.groundtruth[:n], float)
    cfg = config or LioConfig(
        use_imu=use_imu, imu_graph=imu_graph, features=FeatureConfig() if loam_features else None
    )
    slam = LioSlam(seq.imu if cfg.use_imu else None, cfg)
    session = None
    if gate is not None:
        from adaptive_slam.lio.gate import GateSession

        policy, stats, gate_cfg = gate
        session = GateSession(slam, gate_cfg, stats, mode="calibrate" if calibrate else "threshold")
    wall, reading = 0.0, 0.0
    for i in range(n):
        t0 = time.perf_counter()
        scan = seq.scan(i)
        t1 = time.perf_counter()
        if session is None:
            slam.step(scan)
        else:
            session.step(scan, policy)
        wall += time.perf_counter() - t1
        reading += t1 - t0
    times, poses = slam.trajectory()
    metrics = evaluate(slam, times, poses, ref, wall, reading)
    if getattr(seq, "biases_known", False):
        metrics.update(bias_errors(slam, seq.imu, session))
    if session is not None:
        metrics["controller"] = {
            "checkpoint": str(controller),
            "heads": heads,
            "loop_threshold": session.cfg.loop_threshold,
            "keyframe_threshold": session.cfg.keyframe_threshold,
            "prefilter": [session.heuristic.min_translation_m, session.heuristic.min_rotation_rad],
            **session.counts,
            "bias_updates": session.bias_updates,
            "bias_anomalies": session.bias_anomalies,
            "policy_ms_median": float(np.median(policy.ms)) if policy.ms else None,
        }
        if calibrate:
            from adaptive_slam.lio.gate import calibrate_loop_threshold

            u = np.array([c[0] for c in session.calibration])
            v = np.array([c[1] for c in session.calibration], bool)
            metrics["controller"]["calibration"] = {
                "loop_threshold": calibrate_loop_threshold(u, v),
                "attempts": len(u),
                "accepted": int(v.sum()),
                "u": u.tolist(),
                "verified": v.astype(int).tolist(),
            }
    return LioRun(slam, times, poses, ref, metrics)


def bias_errors(slam: LioSlam, imu: Any, session: Any) -> dict[str, Any]:
    """RMSE against the true biases of the back-end's estimate (its IMU state at each keyframe)
    and, with a controller, of the IMU head's smoothed estimate (after each update): acc m/s²,
    gyro rad/s."""

    def truth(stamps: FloatArray) -> FloatArray:
        i = np.clip(np.searchsorted(imu.times, stamps), 0, len(imu.times) - 1)
        return np.hstack([imu.acc_bias[i], imu.gyro_bias[i]])

    def rmse(stamps: FloatArray, est: FloatArray) -> dict[str, float]:
        err = est - truth(stamps)
        return {
            "acc": float(np.sqrt(np.mean(err[:, :3] ** 2))),
            "gyro": float(np.sqrt(np.mean(err[:, 3:] ** 2))),
        }

    out: dict[str, Any] = {}
    rows = [r for r in slam.keyframe_table() if "ba_x" in r]
    if rows:
        cols = ("ba_x", "ba_y", "ba_z", "bg_x", "bg_y", "bg_z")
        est = np.array([[r[c] for c in cols] for r in rows])
        out["bias_rmse_backend"] = rmse(np.array([r["stamp"] for r in rows]), est)
    if session is not None and session.bias_history:
        stamps = np.array([t for t, _ in session.bias_history])
        est = np.array([b for _, b in session.bias_history])
        out["bias_rmse_head"] = rmse(stamps, est)
    return out


def _write_csv(path: Path, rows: list[dict[str, Any]]) -> None:
    columns: list[str] = []
    for row in rows:
        columns += [k for k in row if k not in columns]
    with open(path, "w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=columns, restval="")
        writer.writeheader()
        writer.writerows(rows)


def write_outputs(run: LioRun, staging: Path) -> None:
    """Write the run's files into ``staging`` (see the module docstring); metrics.json too."""
    import open3d as o3d

    from adaptive_slam.atomic import write_json

    traj = Trajectory3D(run.stamps, run.poses)
    traj.write_tum(staging / "trajectory.tum")
    traj.write_kitti(staging / "trajectory.kitti")
    if run.reference is not None:
        Trajectory3D(run.stamps, run.reference).write_tum(staging / "groundtruth.tum")
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(run.slam.map_points()))
    if not o3d.io.write_point_cloud(staging / "map.ply", cloud):
        raise OSError(f"open3d could not write {staging / 'map.ply'}")
    _write_csv(staging / "keyframes.csv", run.slam.keyframe_table())
    _write_csv(staging / "decisions.csv", run.slam.log.rows)
    write_json(staging / "metrics.json", run.metrics)


def run_lio_command(
    data: str,
    out: str,
    reference: str | None,
    use_imu: bool,
    frames: int | None,
    imu_graph: str = "separate",
    loam_features: bool = False,
    controller: str | None = None,
    heads: str = "full",
    loop_threshold: float | None = None,
    calibrate: bool = False,
) -> LioRun:
    """The command: the output location proven first, then :func:`run_lio`, then the set
    written and committed."""
    with OutputSet(out) as outputs:
        run = run_lio(
            data,
            reference=reference,
            use_imu=use_imu,
            frames=frames,
            imu_graph=imu_graph,
            loam_features=loam_features,
            controller=controller,
            heads=heads,
            loop_threshold=loop_threshold,
            calibrate=calibrate,
        )
        with outputs.writing() as staging:
            write_outputs(run, staging)
        outputs.commit()
    return run
