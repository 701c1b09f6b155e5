"""Benchmark: the LIO's tilt and IMU-bias estimates against a simulated drive's truth.

Runs ``lio.slam.LioSlam`` (through ``apps.lio_run.run_lio``) over a drive written by
``adaptive-slam simulate-drive`` with ``LioConfig`` variants and prints, per run, one JSON line:
ATE_T [m] (evo, SE(3) Umeyama, as ``metrics.json``), the largest tilt error of a sweep (the
angle between the estimated and the true up-vector in the LiDAR frame; both worlds are z up) and
at the end, the largest |accelerometer bias| of a keyframe (graph estimate) and of the truth
(``imu.csv``), the largest accelerometer / gyroscope bias error of a keyframe.

Usage::

    python benchmarks/lio_bias.py --data outputs/drives/04 [--frames N] \\
        [--bias-bound ACC GYRO] [--bias-bound-every K] [--walk X] [--inflation X] \\
        [--tilt-prior RAD] [--imu-graph separate|joint] [--correction RAD M] \\
        [--imu-window N] [--set KEY=VALUE ...] [--label TEXT] [--save FILE.npz]
"""

from __future__ import annotations

import argparse
import ast
import json
import sys
import time
from dataclasses import fields, is_dataclass, replace

import numpy as np

from adaptive_slam.apps.lio_run import run_lio
from adaptive_slam.datasets.lio_sequence import read_lio_sequence
from adaptive_slam.errors import ConfigError
from adaptive_slam.lio.imu import ImuNoiseModel
from adaptive_slam.lio.slam import LioConfig


def tilt_errors_deg(est: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """Angle (deg) between the estimated and the true up-vector in the sensor frame, per pose."""
    up_e = est[:, 2, :3]  # R^T e_z: the third row of R
    up_t = ref[:, 2, :3]
    cos = np.sum(up_e * up_t, axis=1) / (
        np.linalg.norm(up_e, axis=1) * np.linalg.norm(up_t, axis=1)
    )
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def with_overrides(cfg: LioConfig, items: list[str], ap: argparse.ArgumentParser) -> LioConfig:
    """``cfg`` with ``--set KEY=VALUE`` items applied (VALUE a Python literal); an unknown
    key or a bad value is the parser's one-line error (exit 2)."""
    for item in items:
        key, _, value = item.partition("=")
        top, _, sub = key.partition(".")  # "features.planar_threshold": a nested dataclass field
        if top not in {f.name for f in fields(LioConfig)}:
            ap.error(f"--set {item}: LioConfig has no field {top!r}")
        try:
            new = ast.literal_eval(value)
            if sub:
                inner = getattr(cfg, top)
                if not is_dataclass(inner) or sub not in {f.name for f in fields(inner)}:
                    ap.error(f"--set {item}: lio.{top} has no field {sub!r}")
                new = replace(inner, **{sub: new})  # type: ignore[type-var]
            cfg = replace(cfg, **{top: new})
        except (ValueError, SyntaxError, ConfigError) as exc:
            ap.error(f"--set {item}: {exc}")
    return cfg


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True)
    ap.add_argument("--frames", type=int)
    ap.add_argument("--bias-bound", type=float, nargs=2, metavar=("ACC", "GYRO"))
    ap.add_argument("--bias-bound-every", type=int, default=1)
    ap.add_argument("--walk", type=float, help="ImuNoiseModel.bias_walk_inflation")
    ap.add_argument("--inflation", type=float, help="ImuNoiseModel.inflation")
    ap.add_argument("--tilt-prior", type=float, help="LioConfig.prior_pose_sigmas[0] (rad)")
    ap.add_argument("--imu-graph", choices=("separate", "joint"), help="LioConfig.imu_graph")
    ap.add_argument(
        "--correction",
        type=float,
        nargs=2,
        metavar=("RAD", "M"),
        help="LioConfig.correction_sigmas (the separate IMU graph's pose priors)",
    )
    ap.add_argument("--imu-window", type=int, help="LioConfig.imu_window")
    ap.add_argument(
        "--set",
        nargs="*",
        default=[],
        metavar="KEY=VALUE",
        help="other LioConfig fields, e.g. local_map_keyframes=40 (VALUE a Python literal)",
    )
    ap.add_argument("--label", default="")
    ap.add_argument("--save", help="write the stamps, poses and reference poses to this .npz")
    args = ap.parse_args(argv)
    cfg = LioConfig()
    noise = cfg.imu_noise
    if args.walk is not None:
        noise = replace(noise, bias_walk_inflation=args.walk)
    if args.inflation is not None:
        noise = replace(noise, inflation=args.inflation)
    cfg = replace(
        cfg,
        imu_noise=ImuNoiseModel(**vars(noise)),
        bias_bound_sigmas=tuple(args.bias_bound) if args.bias_bound else None,
        bias_bound_every=args.bias_bound_every,
    )
    if args.imu_graph is not None:
        cfg = replace(cfg, imu_graph=args.imu_graph)
    if args.correction is not None:
        cfg = replace(cfg, correction_sigmas=tuple(args.correction))
    if args.imu_window is not None:
        cfg = replace(cfg, imu_window=args.imu_window)
    cfg = with_overrides(cfg, args.set, ap)
    if args.tilt_prior is not None:
        cfg = replace(cfg, prior_pose_sigmas=(args.tilt_prior, *cfg.prior_pose_sigmas[1:]))
    start = time.perf_counter()
    run = run_lio(args.data, frames=args.frames, config=cfg)
    wall = time.perf_counter() - start
    assert run.reference is not None
    seq = read_lio_sequence(args.data)
    slam = run.slam
    tilt = tilt_errors_deg(run.poses, run.reference)
    rows = slam.keyframe_table()
    with_bias = [r for r in rows if "ba_x" in r]
    ba = np.array([[r["ba_x"], r["ba_y"], r["ba_z"]] for r in with_bias])
    bg = np.array([[r["bg_x"], r["bg_y"], r["bg_z"]] for r in with_bias])
    stamps = np.array([r["stamp"] for r in with_bias])
    idx = np.clip(np.searchsorted(seq.imu.times, stamps), 0, len(seq.imu.times) - 1)
    ba_true, bg_true = seq.imu.acc_bias[idx], seq.imu.gyro_bias[idx]
    out = {
        "label": args.label,
        "data": args.data,
        "sweeps": int(run.metrics["sweeps"]),
        "bias_bound": args.bias_bound,
        "bias_bound_every": args.bias_bound_every,
        "walk": cfg.imu_noise.bias_walk_inflation,
        "tilt_prior": cfg.prior_pose_sigmas[0],
        "inflation": cfg.imu_noise.inflation,
        "set": args.set,
        "imu_graph": cfg.imu_graph,
        "correction": list(cfg.correction_sigmas),
        "init": slam.init_method,
        "ATE_T_m": round(float(run.metrics["ATE_T_m"]), 4),
        "ATE_T_percent": round(float(run.metrics["ATE_T_percent"]), 4),
        "ATE_R_deg": round(float(run.metrics["ATE_R_deg"]), 3),
        "tilt_max_deg": round(float(tilt.max()), 2),
        "tilt_end_deg": round(float(tilt[-1]), 2),
        "acc_bias_max": round(float(np.linalg.norm(ba, axis=1).max()), 3),
        "acc_bias_true_max": round(float(np.linalg.norm(ba_true, axis=1).max()), 3),
        "acc_bias_err_max": round(float(np.linalg.norm(ba - ba_true, axis=1).max()), 3),
        "gyro_bias_err_max_dps": round(
            float(np.degrees(np.linalg.norm(bg - bg_true, axis=1).max())), 3
        ),
        "wall_s": round(wall, 1),
    }
    if args.save:
        np.savez(args.save, stamps=run.stamps, poses=run.poses, reference=run.reference)
    print(json.dumps(out), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
