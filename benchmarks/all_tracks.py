"""Check that ``adaptive-slam localize`` runs on every shared track: survey (or load) each prior
map and localize the first scans of a lap.

    python benchmarks/all_tracks.py --max-scans 30 --out outputs/all_tracks

Prints one line per track (length, prior-map points, wall time, max error over the scans) and
writes ``OUT/all_tracks.md``.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

from adaptive_slam.sim.track import available_tracks, resolve_track


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--max-scans", type=int, default=30)
    ap.add_argument("--params", default="conservative")
    ap.add_argument("--out", type=Path, default=Path("outputs/all_tracks"))
    args = ap.parse_args()
    lines = ["| track | length [m] | scans | max error [m] | wall [s] |", "|---|---|---|---|---|"]
    failures = 0
    for name in available_tracks():
        out = args.out / name
        cmd = [
            sys.executable,
            "-m",
            "adaptive_slam",
            "localize",
            "--track",
            name,
            "--laps",
            "1",
            "--params",
            args.params,
            "--out",
            str(out),
            "--no-progress",
            f"max_scans={args.max_scans}",
        ]
        start = time.perf_counter()
        proc = subprocess.run(cmd, capture_output=True, text=True)
        wall = time.perf_counter() - start
        if proc.returncode != 0:
            failures += 1
            lines.append(f"| {name} | — | failed: {proc.stderr.strip().splitlines()[-1]} | | |")
        else:
            m = json.loads((out / "metrics.json").read_text())
            length = resolve_track(name).length_m
            lines.append(
                f"| {name} | {length:.0f} | {m['n_scans']} | {m['max_position_error_m']:.2f} | "
                f"{wall:.0f} |"
            )
        print(lines[-1], flush=True)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "all_tracks.md").write_text("\n".join(lines) + "\n")
    return 1 if failures else 0


if __name__ == "__main__":
    raise SystemExit(main())
