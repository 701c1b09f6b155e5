"""Benchmark 2: throughput and memory of the 2D SLAM (scan-to-map with loop closure) on a full log.

Each run is a fresh process (so that its peak RSS is its own) that reads the log, then times
the SLAM alone over every scan — filter, predict, match, keyframes, loop closure, pose graph —
with the config of ``adaptive-slam slam2d`` (``conf/slam2d.yaml``, the log's odometry used when
it has some, plus the given ``key=value`` overrides), sampling the resident set size every 500
scans. Prints one row per run (scans/s, peak RSS, RSS growth over the second half of the log per
1,000 scans and per keyframe kept) and the machine's load before and after, since a shared
machine's figure is not an idle one's. Usage::

    python benchmarks/slam2d_speed.py [--log ../shared/data/raw2d/intel.clf.gz] [--runs 3]
        [--json outputs/slam2d_speed.json] [key=value ...]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

SAMPLE_EVERY = 500


def _rss_mb() -> float:
    """The current resident set size (MiB), from /proc (Linux)."""
    with open("/proc/self/status") as handle:
        for line in handle:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return float("nan")


def _child(log_path: str, overrides: list[str]) -> dict[str, Any]:
    from adaptive_slam.cli import _compose, load_log
    from adaptive_slam.config_build import build_dataclass
    from adaptive_slam.slam2d.config import Slam2DCommandConfig
    from adaptive_slam.slam2d.run import resolve_odometry
    from adaptive_slam.slam2d.slam import Slam2D

    cfg = build_dataclass(
        Slam2DCommandConfig, _compose("slam2d", [f"log={json.dumps(log_path)}", *overrides])
    )
    log = load_log(cfg.log, interpolate_odometry=cfg.interpolate_odometry)
    config = resolve_odometry(cfg.slam, log)
    slam = Slam2D(config)
    samples: list[tuple[int, int, float]] = [(0, 0, _rss_mb())]
    start = time.perf_counter()
    for n, scan in enumerate(log.scans, start=1):
        slam.step(scan)
        if n % SAMPLE_EVERY == 0 or n == len(log):
            samples.append((n, len(slam.keyframes), _rss_mb()))
    seconds = time.perf_counter() - start
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # KiB on Linux
    return {
        "log": log_path,
        "n_scans": len(log),
        "seconds": seconds,
        "scans_per_second": len(log) / seconds,
        "peak_rss_mb": peak,
        "n_keyframes": len(slam.keyframes),
        "n_loop_closures": slam.counters["n_loop_closures"],
        "use_odometry": config.tracking.use_odometry,
        "samples": samples,
    }


def _growth(samples: list[list[float]]) -> tuple[float, float]:
    """RSS growth over the second half of the run: MiB per 1,000 scans and KiB per keyframe."""
    half = [s for s in samples if s[0] >= samples[-1][0] / 2]
    (n0, k0, r0), (n1, k1, r1) = half[0], half[-1]
    per_scans = 1000.0 * (r1 - r0) / max(n1 - n0, 1)
    per_kf = 1024.0 * (r1 - r0) / max(k1 - k0, 1)
    return per_scans, per_kf


def _load() -> str:
    one, five, fifteen = os.getloadavg()
    return f"load average {one:.2f} / {five:.2f} / {fifteen:.2f} on {os.cpu_count()} CPUs"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--log", default=None, help="default: the data root's raw2d/intel.clf.gz")
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--json", default=None, help="also write the runs here")
    parser.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("overrides", nargs="*", help="slam2d config overrides (key=value)")
    args = parser.parse_args()
    if args.child:
        print(json.dumps(_child(args.log, args.overrides)))
        return 0
    log = args.log
    if log is None:
        from adaptive_slam.paths import data_path

        found = data_path("raw2d/intel.clf.gz")
        if found is None:
            print("shared data not found: set ADAPTIVE_SLAM_DATA or pass --log", file=sys.stderr)
            return 1
        log = str(found)
    if not Path(log).exists():
        print(f"--log {log}: file not found", file=sys.stderr)
        return 2
    if args.runs < 1:
        print(f"--runs {args.runs}: must be at least 1", file=sys.stderr)
        return 2
    print(f"before: {_load()}")
    runs = []
    for _ in range(args.runs):
        cmd = [sys.executable, __file__, "--child", "--log", log, *args.overrides]
        done = subprocess.run(cmd, capture_output=True, text=True, check=False)
        if done.returncode != 0:
            print(done.stderr.strip().splitlines()[-1] if done.stderr else "run failed")
            return 1
        runs.append(json.loads(done.stdout.strip().splitlines()[-1]))
    print(f"after: {_load()}\n")
    print(
        "| run | scans | keyframes | loops | odometry | seconds | scans/s | peak RSS (MiB) | "
        "RSS growth, 2nd half (MiB / 1k scans) | (KiB / keyframe) |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    for i, r in enumerate(runs, start=1):
        per_scans, per_kf = _growth(r["samples"])
        print(
            f"| {i} | {r['n_scans']} | {r['n_keyframes']} | {r['n_loop_closures']} | "
            f"{r['use_odometry']} | {r['seconds']:.1f} | {r['scans_per_second']:.0f} | "
            f"{r['peak_rss_mb']:.0f} | {per_scans:.2f} | {per_kf:.1f} |"
        )
    rates = sorted(r["scans_per_second"] for r in runs)
    print(f"\nmedian {rates[len(rates) // 2]:.0f} scans/s over {len(runs)} runs of {log}")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(runs, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
