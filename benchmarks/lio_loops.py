"""Loop closure of the heuristic LIO on the synthetic block of ``adaptive_slam.lio.synthetic``
(the simulated KITTI drives 04 and 00's prefix hold no revisit).

    python benchmarks/lio_loops.py [--sweeps 700] [--seed 2] [--imu-graph separate|joint]

Three laps' worth of sweeps (32 × 512 LiDAR, 80 × 60 m block at up to 8 m/s) through
``lio.slam.run`` with the default configuration; prints the ATE (evo, SE(3) Umeyama), the
keyframes, the loop attempts by source, the accepted ones and the wrong ones (the constraint
more than 1 m or 5° from the true relative pose of the two keyframes; evaluation only).
"""

from __future__ import annotations

import argparse

import numpy as np

from adaptive_slam.apps.lio_run import WRONG_LOOP_DEG, WRONG_LOOP_M
from adaptive_slam.geometry import se3
from adaptive_slam.lio.slam import LioConfig, run
from adaptive_slam.lio.synthetic import synthetic_drive
from adaptive_slam.metrics.se3_errors import se3_errors
from adaptive_slam.sim.lidar3d import LidarModel


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sweeps", type=int, default=700)
    parser.add_argument("--seed", type=int, default=2)
    parser.add_argument(
        "--imu-graph", choices=("separate", "joint"), default="separate", help="LioConfig.imu_graph"
    )
    args = parser.parse_args()
    lidar = LidarModel(n_rings=32, n_columns=512, max_range_m=80.0)
    seq = synthetic_drive(args.sweeps, seed=args.seed, width_m=80, height_m=60, lidar=lidar)
    slam = run(seq, LioConfig(imu_graph=args.imu_graph))
    stamps, poses = slam.trajectory()
    assert seq.groundtruth is not None
    m = se3_errors(seq.groundtruth, poses, stamps)
    truth = seq.groundtruth
    wrong, sources = 0, {}
    for lp in slam.loops:
        rel = se3.between(truth[slam.kf_sweep[lp.match]], truth[slam.kf_sweep[lp.query]])
        err_m = se3.translation_error(rel, lp.relative)
        err_deg = float(np.degrees(se3.rotation_error_rad(rel, lp.relative)))
        wrong += int(lp.accepted and (err_m > WRONG_LOOP_M or err_deg > WRONG_LOOP_DEG))
        sources[lp.source] = sources.get(lp.source, 0) + 1
    print(
        f"{len(stamps)} sweeps, {m['path_length_m']:.0f} m: ATE_T {m['ATE_T_m']:.4f} m, "
        f"{len(slam.kf_poses)} keyframes, {len(slam.loops)} loop attempts {sources}, "
        f"{sum(lp.accepted for lp in slam.loops)} accepted, {wrong} wrong"
    )


if __name__ == "__main__":
    main()
