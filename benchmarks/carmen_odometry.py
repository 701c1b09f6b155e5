"""How far a wheel-odometry prior takes the 2D SLAM on the shared CARMEN logs.

The shared logs carry no usable wheel odometry: their odometry fields equal the corrected poses.
Benchmark 3 therefore runs LiDAR-only, as the issue asks. This benchmark answers a different
question, for users whose robots have odometry: how accurate is the same SLAM (scan-to-map and
loop closure, ``use_odometry``) when its motion prediction comes from odometry of a given
quality? The odometry is the reference's increments with the simulator's seeded wheel-odometry
errors (:class:`adaptive_slam.sim.OdometryNoise`: per step 2 % of the step's length in
translation, 2 % of the turn plus 0.005 rad/m in rotation; per run a 1 % distance scale error
and a 0.004 rad/m heading drift, all as standard deviations), scaled by each ``--noise`` factor
(0: perfect odometry). The reference serves as the input here, so these figures are **not**
LiDAR-only results.

Usage::

    python benchmarks/carmen_odometry.py --out outputs/bench_odometry [--noise 0,1,3]
        [--logs intel,aces] [--seed 0] [key=value ...]
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from adaptive_slam.atomic import write_json
from adaptive_slam.cli import _compose
from adaptive_slam.config_build import build_dataclass
from adaptive_slam.datasets import ScanLog, read_scan_log
from adaptive_slam.paths import carmen_logs
from adaptive_slam.sim import OdometryNoise, integrate_odometry
from adaptive_slam.slam2d.config import Slam2DConfig
from adaptive_slam.slam2d.run import run_slam2d

FloatArray = NDArray[np.float64]


def scaled_noise(factor: float) -> OdometryNoise:
    """The default wheel-odometry error model with every standard deviation times ``factor``."""
    base = OdometryNoise()
    return OdometryNoise(**{k: factor * v for k, v in asdict(base).items()})


def with_odometry(log: ScanLog, odometry: FloatArray) -> ScanLog:
    """The log with each scan's odometry field replaced by the row of ``odometry``."""
    scans = [replace(s, odometry=odometry[i].copy()) for i, s in enumerate(log.scans)]
    return replace(log, scans=scans)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--out", default="outputs/bench_odometry")
    parser.add_argument(
        "--noise", default="0,1,3", help="comma-separated factors of the default odometry noise"
    )
    parser.add_argument("--logs", default="", help="comma-separated log stems (default: all)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("overrides", nargs="*", help="slam2d config overrides, key=value")
    args = parser.parse_args()
    logs = carmen_logs(args.logs)
    if logs is None:
        print("shared data not found: set ADAPTIVE_SLAM_DATA", file=sys.stderr)
        return 1
    levels = [float(x) for x in args.noise.split(",")]
    base = _compose("slam2d", ["slam.tracking.use_odometry=true", *args.overrides])
    rows = []
    print(
        "| log | odometry noise | ATE RMSE (m) | rel. trans mean ± std (m) | bad steps | loops | "
        "wrong loops |"
    )
    print("|---|---|---|---|---|---|---|")
    for path in logs:
        name = path.name.split("-corrected")[0]
        log = read_scan_log(path)
        reference = log.logged_trajectory()
        if reference is None or len(reference) != len(log):
            print(f"{path}: not every scan has pose fields to build odometry from", file=sys.stderr)
            return 1
        for a in levels:
            rng = np.random.default_rng(args.seed)
            config = build_dataclass(Slam2DConfig, dict(base["slam"]), prefix="slam")
            odom = integrate_odometry(reference.poses, rng, scaled_noise(a))
            run = run_slam2d(with_odometry(log, odom), config, reference=reference, progress=False)
            m = {**run.metrics, "log": name, "odometry_noise_factor": a, "seed": args.seed}
            rows.append(m)
            print(
                f"| {name} | {a:g}× | {m['ate_rmse_m']:.3f} | {m['relations_trans_mean_m']:.3f} ± "
                f"{m['relations_trans_std_m']:.3f} | {m['rpe_bad_steps']} | "
                f"{m['n_loop_closures']} | {m['loops_wrong']} |",
                flush=True,
            )
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    stems = "_".join(sorted({r["log"] for r in rows})) or "none"
    write_json(out / f"summary_{stems}.json", rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
