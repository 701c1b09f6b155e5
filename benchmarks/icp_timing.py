"""Benchmark 1: alignment time per ICP variant on a 360-beam scan pair (the paper's A/B pair of
the simulated room, RPLIDAR-A1-like sensor).

Two timings per variant: ``fresh`` builds the target's KD-tree (and normals, for point-to-plane)
inside every call, as the paper's 278 ms includes the normals; ``prepared`` reuses a prebuilt
target, as the SLAM does when many scans align to one local map. Usage::

    python benchmarks/icp_timing.py [--repeats 200]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from adaptive_slam.icp2d import VARIANTS, TargetCloud, register
from adaptive_slam.sim import simulate_ab_pair
from adaptive_slam.slam2d.filters import ScanFilterConfig, scan_to_points


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--repeats", type=int, default=200)
    args = parser.parse_args()
    a, b, _ = simulate_ab_pair(seed=0)
    filt = ScanFilterConfig(min_range_m=0.15)
    pa, _ = scan_to_points(a, filt)
    pb, _ = scan_to_points(b, filt)
    print(f"source {len(pb)} points, target {len(pa)} points, {args.repeats} repeats")
    print("| variant | iterations | fresh target: median (p90) ms | prepared target: median ms |")
    print("|---|---|---|---|")
    for variant in VARIANTS:
        fresh, prepared = [], []
        target = TargetCloud(pa)
        _ = target.normals
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            res = register(pb, pa, variant=variant)
            fresh.append(1e3 * (time.perf_counter() - t0))
            t0 = time.perf_counter()
            register(pb, target, variant=variant)
            prepared.append(1e3 * (time.perf_counter() - t0))
        print(
            f"| {variant} | {res.iterations} | {np.median(fresh):.2f} "
            f"({np.percentile(fresh, 90):.2f}) | {np.median(prepared):.2f} |"
        )


if __name__ == "__main__":
    main()
