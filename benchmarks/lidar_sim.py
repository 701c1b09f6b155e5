"""Benchmark: build time of a race-track world and time per simulated 3D LiDAR scan.

Builds the ``TrackWorld`` of a track (default the IMS oval, default ``WorldConfig``), then casts
``--repeats`` scans along the track (one every 5 m, the sensor driving at ``--speed`` m/s) with
both sensor presets (``spinning64``: 64 × 1024, 360°; ``luminar_iris``: 64 × 1024, 120°), with and
without motion distortion, and prints the median (p90) milliseconds per scan and the points per
scan. The world's build time, triangle count and the process's peak memory come first. Usage::

    python benchmarks/lidar_sim.py [--track IMS] [--repeats 50] [--speed 60] [--seed 0]
"""

from __future__ import annotations

import argparse
import resource
import time

import numpy as np

from adaptive_slam.sim.lidar3d import LidarModel, cast_scan
from adaptive_slam.sim.track import resolve_track
from adaptive_slam.sim.track_world import TrackWorld
from adaptive_slam.sim.world_config import WorldConfig


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--track", default="IMS", help="track name or csv path")
    parser.add_argument("--repeats", type=int, default=50)
    parser.add_argument("--speed", type=float, default=60.0, help="vehicle speed in m/s")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    track = resolve_track(args.track)
    t0 = time.perf_counter()
    world = TrackWorld.build(track, WorldConfig(seed=args.seed))
    build_s = time.perf_counter() - t0
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    kinds = [kind for _, _, kind in world.sections]
    print(
        f"track {track.name}: {track.length_m:.0f} m, {len(kinds)} sections "
        f"({kinds.count('walled')} walled, {kinds.count('open')} open, "
        f"{kinds.count('mixed')} mixed)"
    )
    print(
        f"world build {build_s:.2f} s, {world.n_triangles} triangles "
        f"({world.n_ground_triangles} ground), peak RSS {peak_mb:.0f} MB"
    )
    print(f"{args.repeats} scans per row, sensor at {args.speed:.0f} m/s")
    print("| sensor | motion distortion | median (p90) ms per scan | points per scan |")
    print("|---|---|---|---|")
    for model in (LidarModel.spinning64(), LidarModel.luminar_iris()):
        for distortion in (False, True):
            rng = np.random.default_rng(args.seed)
            period = 1.0 / model.rate_hz
            # One warm-up scan: the first query of a model builds its cached ray table.
            cast_scan(world.scene, model, world.pose_along(0.0, args.speed), rng)
            times, points = [], []
            for k in range(args.repeats):
                s0 = 5.0 * k
                pose_at = world.pose_along(s0, args.speed, t0=k * period)
                t0 = time.perf_counter()
                scan = cast_scan(
                    world.scene,
                    model,
                    pose_at,
                    rng,
                    stamp=k * period,
                    index=k,
                    motion_distortion=distortion,
                )
                times.append(1e3 * (time.perf_counter() - t0))
                points.append(len(scan))
            print(
                f"| {model.name} | {'yes' if distortion else 'no'} | {np.median(times):.2f} "
                f"({np.percentile(times, 90):.2f}) | {np.mean(points):.0f} |"
            )


if __name__ == "__main__":
    main()
