"""Speed of the LIO back-end with the heuristic decisions (issue 16 D), and the cost of its
decision hooks.

    python benchmarks/lio_speed.py --data outputs/drives/04 --frames 150

Runs ``adaptive_slam.lio.slam.LioSlam`` (defaults: LIO-SAM rules, GICP, one small_gicp
thread) over the first ``--frames`` sweeps of a drive folder (64 × 1024 sweeps from
``adaptive-slam simulate-drive``), the sweeps read into memory first (the reading is not
counted, as ``benchmarks/lio_table.py`` counts its peers), and prints:

- scans/s by wall time and by this process's CPU time (the machine is shared: ``uptime``'s
  load before and after is printed with them; the CPU figure is what one free core gives);
- the mean wall time of each stage per sweep (predict, cloud = crop + LOAM features + de-skew +
  voxels, register, graph, loops, local map);
- the decision hooks' cost per keyframe: each keyframe's keyframe and loop decisions together
  (the candidates' assembly from the pipeline's state, the ``Decisions`` call and the audit
  record), median / p99 / max, in the run; then the same decisions replayed from the audit log
  through ``HeuristicDecisions`` + ``DecisionLog`` 100 times, where the machine's load cannot
  inflate single calls; the retrieval (radius search + Scan Context) is listed apart.

``--json FILE`` writes the figures too.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from adaptive_slam.datasets.lio_sequence import read_lio_sequence
from adaptive_slam.lio.decisions import (
    DecisionLog,
    HeuristicDecisions,
    KeyframeCandidate,
    LoopCandidate,
)
from adaptive_slam.lio.slam import LioConfig, LioSlam

sys.path.insert(0, str(Path(__file__).parent))
from lio_bias import with_overrides  # noqa: E402  (the --set parser of the LIO benchmarks)


def uptime() -> str:
    """``uptime``'s output (the machine's load)."""
    return subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()


def per_keyframe_hook_ms(slam: LioSlam) -> np.ndarray:
    """Hook time of each keyframe: its keyframe decision plus the loop decision that follows."""
    out: list[float] = []
    for row, ms in zip(slam.log.rows, slam.log.hook_ms, strict=True):
        if row["kind"] == "keyframe":
            if row["decision"]:
                out.append(ms)
        elif out:
            out[-1] += ms
    return np.asarray(out)


def replay_ms(slam: LioSlam, repeats: int = 100) -> float:
    """Mean µs-level cost (in ms) of one keyframe's decisions replayed from the audit log."""
    kf_fields = KeyframeCandidate.__dataclass_fields__
    lc_fields = LoopCandidate.__dataclass_fields__
    cands: list[Any] = []
    for row in slam.log.rows:
        if row["kind"] == "keyframe":
            cands.append(KeyframeCandidate(**{k: row[k] for k in kf_fields}))
        else:
            cands.append(LoopCandidate(**{k: row[k] for k in lc_fields}))
    hooks = HeuristicDecisions()
    n_kf = max(len(slam.kf_poses) - 1, 1)
    start = time.perf_counter()
    for _ in range(repeats):
        log = DecisionLog()
        for c in cands:
            if isinstance(c, KeyframeCandidate):
                log.keyframe(hooks, c, time.perf_counter())
            else:
                log.loop(hooks, c, time.perf_counter())
    return 1e3 * (time.perf_counter() - start) / (repeats * n_kf)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--data", default="outputs/drives/04", help="a drive folder")
    parser.add_argument("--frames", type=int, default=150, help="sweeps to run")
    parser.add_argument("--threads", type=int, default=1, help="small_gicp threads")
    parser.add_argument("--json", help="also write the figures to this JSON file")
    parser.add_argument(
        "--set", nargs="*", default=[], metavar="KEY=VALUE", help="other LioConfig fields"
    )
    args = parser.parse_args()
    seq = read_lio_sequence(args.data)
    n = min(args.frames, len(seq))
    scans = [seq.scan(i) for i in range(n)]
    points = int(np.mean([len(s) for s in scans]))
    load_before = uptime()
    cfg = with_overrides(LioConfig(num_threads=args.threads), args.set, parser)
    slam = LioSlam(seq.imu, cfg)
    wall0, cpu0 = time.perf_counter(), time.process_time()
    for scan in scans:
        slam.step(scan)
    wall, cpu = time.perf_counter() - wall0, time.process_time() - cpu0
    load_after = uptime()
    hook = per_keyframe_hook_ms(slam)
    fig: dict[str, Any] = {
        "data": str(args.data),
        "sweeps": n,
        "points_per_sweep": points,
        "cpus": os.cpu_count(),
        "threads": args.threads,
        "set": args.set,
        "uptime_before": load_before,
        "uptime_after": load_after,
        "scans_per_s_wall": n / wall,
        "scans_per_s_cpu": n / cpu,
        "stage_ms_per_sweep": {k: v / n for k, v in slam.stage_ms.items()},
        "keyframes": len(slam.kf_poses),
        "hook_ms_per_keyframe": {
            "median": float(np.median(hook)),
            "p99": float(np.percentile(hook, 99)),
            "max": float(hook.max()),
        },
        "hook_ms_per_keyframe_replayed": replay_ms(slam),
        "retrieval_ms_median": float(np.median(slam.retrieval_ms)) if slam.retrieval_ms else 0.0,
    }
    print(f"{n} sweeps of {points} points from {args.data}, {args.threads} small_gicp thread(s)")
    print(f"load before: {load_before}\nload after:  {load_after}")
    print(f"scans/s: {fig['scans_per_s_wall']:.2f} wall, {fig['scans_per_s_cpu']:.2f} CPU time")
    print(
        "stage ms/sweep: " + ", ".join(f"{k} {v:.1f}" for k, v in fig["stage_ms_per_sweep"].items())
    )
    h = fig["hook_ms_per_keyframe"]
    print(
        f"hooks per keyframe ({fig['keyframes']} keyframes): median {h['median']:.3f} ms, "
        f"p99 {h['p99']:.3f} ms, max {h['max']:.3f} ms; replayed "
        f"{fig['hook_ms_per_keyframe_replayed']:.4f} ms; retrieval median "
        f"{fig['retrieval_ms_median']:.2f} ms"
    )
    if args.json:
        Path(args.json).write_text(json.dumps(fig, indent=2) + "\n")


if __name__ == "__main__":
    main()
