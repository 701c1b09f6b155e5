"""Loop closure of the heuristic LIO on the synthetic block of ``adaptive_slam.lio.synthetic``
(the simulated KITTI drives 04 and 00's prefix hold no revisit).

    python benchmarks/lio_loops.py [--sweeps 700] [--seed 2] [--imu-graph separate|joint] \
        [--controller CKPT [--heads full|imu_kf|imu] [--loop-threshold TAU | --calibrate]]

Three laps' worth of sweeps (32 × 512 LiDAR, 80 × 60 m block at up to 8 m/s) through
``lio.slam.run`` with the default configuration; prints the ATE (evo, SE(3) Umeyama), the
keyframes, the loop attempts by source, the accepted ones and the wrong ones (the constraint
more than 1 m or 5° from the true relative pose of the two keyframes; evaluation only).

With ``--controller`` (a checkpoint of ``adaptive-slam train experiment=multitask_lio``) the
multitask controller decides (``lio.gate``, deployed); ``--calibrate`` verifies every loop
candidate's best stream and prints τ (``lio.gate.calibrate_loop_threshold``: the best F1 of
u ≥ τ against the verification) — the multitask controller's τ is calibrated on this block with
a seed the training did not use (3), then frozen (``--loop-threshold``).
"""

from __future__ import annotations

import argparse

import numpy as np

from adaptive_slam.apps.lio_controller import load_controller
from adaptive_slam.apps.lio_run import WRONG_LOOP_DEG, WRONG_LOOP_M
from adaptive_slam.geometry import se3
from adaptive_slam.lio.gate import GateSession, calibrate_loop_threshold
from adaptive_slam.lio.slam import LioConfig, LioSlam, run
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
    parser.add_argument("--controller", metavar="CKPT", help="the multitask controller")
    parser.add_argument("--heads", default="full", choices=("imu", "imu_kf", "full"))
    parser.add_argument("--loop-threshold", type=float, metavar="TAU")
    parser.add_argument("--calibrate", action="store_true", help="calibrate tau (see above)")
    args = parser.parse_args()
    gate = None
    if args.controller:
        gate = load_controller(args.controller, args.heads, args.loop_threshold)
    lidar = LidarModel(n_rings=32, n_columns=512, max_range_m=80.0)
    seq = synthetic_drive(args.sweeps, seed=args.seed, width_m=80, height_m=60, lidar=lidar)
    config = LioConfig(imu_graph=args.imu_graph)
    session = None
    if gate is None:
        slam = run(seq, config)
    else:
        policy, stats, gate_cfg = gate
        slam = LioSlam(seq.imu, config)
        session = GateSession(
            slam, gate_cfg, stats, mode="calibrate" if args.calibrate else "threshold"
        )
        for i in range(len(seq.stamps)):
            session.step(seq.scan(i), policy)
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
    if session is not None:
        print(f"controller: {session.counts}, tau {session.cfg.loop_threshold}")
    if session is not None and args.calibrate:
        u = np.array([c[0] for c in session.calibration])
        v = np.array([c[1] for c in session.calibration], bool)
        print(
            f"calibration: {len(u)} verified candidates, {int(v.sum())} passed; "
            f"u of the passed {np.round(np.sort(u[v]), 3).tolist()}, "
            f"of the failed {np.round(np.sort(u[~v]), 3).tolist()}; "
            f"tau = {calibrate_loop_threshold(u, v):.4f}"
        )


if __name__ == "__main__":
    main()
