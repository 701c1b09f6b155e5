"""Were the revisions of ``slam.tracking.revise_previous`` right? An audit against the reference.

Runs the LiDAR-only scan-to-map SLAM with loop closure and the one-scan revision on shared CARMEN
logs. At every scan where the previous one kept a runner-up, it compares both poses of that
previous scan with the reference. The comparison is the motion from the scan before, as tracked,
against the reference's motion, and a pose within 0.2 m and 3° of it counts as right. Each check
is then one of:

- ``right``: revised, and only the runner-up was right;
- ``wrong``: revised to a runner-up that was not right;
- ``missed``: kept, though only the runner-up was right.

A user reading ``n_revisions`` in ``metrics.json`` cannot tell these apart; this script can,
because it reads the reference. Usage::

    python benchmarks/revision_audit.py [--logs intel,orebro] [--voxel 0.05] [--margin 0.15]
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace

import numpy as np

from adaptive_slam.datasets import read_scan_log
from adaptive_slam.geometry import se2
from adaptive_slam.paths import carmen_logs
from adaptive_slam.slam2d.config import Slam2DConfig
from adaptive_slam.slam2d.slam import Slam2D

RIGHT_M, RIGHT_DEG = 0.2, 3.0


def _error(truth: np.ndarray, estimate: np.ndarray) -> tuple[float, float]:
    e = se2.between(truth, estimate)
    return float(np.hypot(e[0], e[1])), float(np.degrees(abs(e[2])))


def audit(path: str, voxel: float, margin: float) -> dict[str, int]:
    """Run one log; print every revision and every missed one; return the counts."""
    base = Slam2DConfig()
    tracking = replace(
        base.tracking, revise_previous=True, revision_margin=margin, local_map_voxel_m=voxel
    )
    slam = Slam2D(replace(base, tracking=tracking))
    log = read_scan_log(path)
    tracked: dict[int, np.ndarray] = {}  # each scan's pose when it was tracked
    reference: dict[int, np.ndarray] = {}
    order: list[int] = []
    counts = {"checks": 0, "revisions": 0, "right": 0, "wrong": 0, "missed": 0}
    for scan in log.scans:
        # the runner-up the previous scan kept (private: the audit needs what the run hides)
        rival, chosen = slam.tracker.rival, slam.tracker.last_pose.copy()
        result = slam.step(scan)
        if result.skipped or scan.logged_pose is None:
            continue
        revised = bool(result.stats.get("revised_previous"))
        if rival is not None and len(order) >= 2:
            before, prev = order[-2], order[-1]
            truth = se2.between(reference[before], reference[prev])
            e_chosen = _error(truth, se2.between(tracked[before], chosen))
            e_rival = _error(truth, se2.between(tracked[before], rival.pose))
            chosen_ok = e_chosen[0] < RIGHT_M and e_chosen[1] < RIGHT_DEG
            rival_ok = e_rival[0] < RIGHT_M and e_rival[1] < RIGHT_DEG
            counts["checks"] += 1
            counts["revisions"] += revised
            verdict = ""
            if revised:
                verdict = "right" if rival_ok and not chosen_ok else "wrong" if not rival_ok else ""
            elif rival_ok and not chosen_ok:
                verdict = "missed"
            if verdict:
                counts[verdict] += 1
            if revised or verdict:
                print(
                    f"  scan {prev:5d} revised={revised!s:5} chosen off {e_chosen[0]:5.2f} m "
                    f"{e_chosen[1]:5.1f}° (rank {rival.chosen_rank:.3f}), runner-up off "
                    f"{e_rival[0]:5.2f} m {e_rival[1]:5.1f}° (rank {rival.rank:.3f}) {verdict}"
                )
            if revised:
                tracked[prev] = rival.pose.copy()
        tracked[scan.index] = result.pose.copy()
        reference[scan.index] = np.asarray(scan.logged_pose, dtype=float)
        order.append(scan.index)
    return counts


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--logs", default="", help="comma-separated log stems (default: all)")
    parser.add_argument("--voxel", type=float, default=0.05, help="local-map voxel size (m)")
    parser.add_argument("--margin", type=float, default=0.15, help="revision_margin")
    args = parser.parse_args()
    logs = carmen_logs(args.logs)
    if logs is None:
        print("shared data not found: set ADAPTIVE_SLAM_DATA", file=sys.stderr)
        return 1
    rows = []
    for log in logs:
        name = log.name.split("-corrected")[0]
        print(name)
        rows.append((name, audit(str(log), args.voxel, args.margin)))
    print("\n| log | checks | revisions | right | wrong | missed |\n|---|---|---|---|---|---|")
    for name, c in rows:
        print(
            f"| {name} | {c['checks']} | {c['revisions']} | {c['right']} | {c['wrong']} | "
            f"{c['missed']} |"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
