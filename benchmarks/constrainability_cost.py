"""Benchmark: cost of the constrainability score (racing paper, section II-A) per scan.

Times, on 5k / 20k / 60k correspondences (80 % point-to-plane, 20 % point-to-point, sensor-frame
points within 50 m), the score itself (``constrainability_score``: the diagonal ``C^tot`` and its
normalisation), the full normal matrix ``H`` the paper avoids, its eigenvalues (the baseline
context), and the correspondence search at the initial guess against a prebuilt KD-tree of a
map with as many points (the score's real cost in the pipeline). Median (p90) milliseconds over
``--repeats`` calls, one process, the numpy / pykdtree thread settings as found. Usage::

    python benchmarks/constrainability_cost.py [--repeats 50]
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import numpy as np
from pykdtree.kdtree import KDTree

from adaptive_slam.lidar import (
    constrainability_score,
    correspondences_for_score,
    hessian_eigenvalues,
    normal_matrix,
)


def timed(fn: Callable[[], object], repeats: int) -> tuple[float, float]:
    """Median and 90th percentile wall time of ``fn()`` in ms (one warm-up call first)."""
    fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(1e3 * (time.perf_counter() - t0))
    return float(np.median(times)), float(np.percentile(times, 90))


def row(n: int, repeats: int, rng: np.random.Generator) -> list[tuple[float, float]]:
    """Timings of one correspondence count ``n``: score, H, eigenvalues, search + score."""
    n_pl = int(0.8 * n)
    pts = rng.uniform(-50.0, 50.0, (n, 3))
    nrm = rng.normal(size=(n_pl, 3))
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    p_pl, p_pp = pts[:n_pl], pts[n_pl:]
    # a map of as many points, a normal for 80 % of them; the scan is the map seen from identity
    map_nrm = np.vstack([nrm, np.full((n - n_pl, 3), np.nan)])
    tree = KDTree(pts)
    scan = pts + rng.normal(scale=0.02, size=pts.shape)
    return [
        timed(lambda: constrainability_score(p_pl, nrm, p_pp), repeats),
        timed(lambda: normal_matrix(p_pl, nrm, p_pp), repeats),
        timed(lambda: hessian_eigenvalues(p_pl, nrm, p_pp), repeats),
        timed(
            lambda: correspondences_for_score(scan, pts, map_nrm, np.eye(4), 1.0, tree).score(),
            repeats,
        ),
    ]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--repeats", type=int, default=50)
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    print(f"{args.repeats} repeats; median (p90) ms")
    print("| correspondences | score | normal matrix H | eigenvalues of H | search + score |")
    print("|---|---|---|---|---|")
    for n in (5_000, 20_000, 60_000):
        cells = row(n, args.repeats, rng)
        print(f"| {n} | " + " | ".join(f"{m:.3f} ({p:.3f})" for m, p in cells) + " |")


if __name__ == "__main__":
    main()
