"""Benchmark 3 (and 2): accuracy and throughput of the 2D SLAM on every shared CARMEN log.

Runs ``adaptive-slam slam2d`` in-process on each ``carmen/*.gz`` of the data root in the given
modes,
using only the scans (the logged corrected poses serve as the reference, never as input), and prints
one Markdown table ("bad steps": consecutive scans whose relative pose is off by more than 0.3 m
or 3°, the tracker's wrong decisions; "wrong loops": accepted closures off the reference by more
than that; "revisits beyond radius": keyframes that truly came back to an old place which the
estimate had drifted too far from for any closure search to propose it). Where the published
relations of Kümmerle et al. 2009 share scans with a corrected log (Intel: 109 of 2984 relations,
the log re-timed by ``PUBLISHED[name]``'s offset), a second table scores every run on them, for
the like-for-like comparison with the published scan-matching and graph-mapping figures. The
corrected logs' odometry fields hold the corrected poses, so these runs are LiDAR-only
(``--no-odometry``).

``--raw`` runs the raw logs instead (``raw2d/*.clf.gz``: Intel, FR079, ACES at full rate with
their wheel odometry; scan-to-map with loop closure and the command's defaults, the odometry
on) and scores each on all its published relations, printing our relations error beside graph
mapping's published figure (Kümmerle et al. 2009; ``GRAPH_MAPPING``) and whether the target
holds (mean and std at or below graph mapping's, rotation mean ≤ 0.5°). Usage::

    python benchmarks/carmen_accuracy.py --out outputs/bench_carmen [--modes scan2scan,scan2map_lc]
        [--logs intel,aces] [--repeat-voxels 0.04,0.06] [--table-only] [key=value ...]
    python benchmarks/carmen_accuracy.py --raw --out outputs/bench_raw [--logs intel]
        [--table-only] [key=value ...]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from adaptive_slam.cli import main as cli_main
from adaptive_slam.datasets import read_relations, read_scan_log
from adaptive_slam.datasets.log import on_scan_clock, scan_times
from adaptive_slam.errors import AdaptiveSlamError
from adaptive_slam.geometry.trajectory import read_trajectory
from adaptive_slam.metrics import relations_metric
from adaptive_slam.paths import carmen_logs, data_path

MODES = {
    "scan2scan": ["--mode", "scan2scan", "--no-loop-closure", "--no-odometry"],
    "scan2map": ["--mode", "scan2map", "--no-loop-closure", "--no-odometry"],
    "scan2map_lc": ["--mode", "scan2map", "--loop-closure", "--no-odometry"],
}

# graph mapping's published relations error on the raw logs, mean and std in metres
# (Kümmerle et al., Autonomous Robots 27, 2009; the shared data's README)
GRAPH_MAPPING = {"intel": (0.031, 0.026), "fr079": (0.056, 0.042), "aces": (0.044, 0.044)}
ROTATION_TARGET_DEG = 0.5


def _raw(args: argparse.Namespace) -> int:
    """Run (or with --table-only, read) every raw log and print the table against the
    published graph-mapping figures."""
    folder = data_path("raw2d")
    relations = data_path("relations")
    if folder is None or relations is None:
        print("shared data not found: set ADAPTIVE_SLAM_DATA", file=sys.stderr)
        return 1
    wanted = set(args.logs.split(",")) if args.logs else set(GRAPH_MAPPING)
    rows = []
    for log in sorted(folder.glob("*.clf.gz")):
        name = log.name.split(".")[0]
        if name not in wanted or not (relations / f"{name}.relations").exists():
            continue
        out = Path(args.out) / name
        if not args.table_only:
            argv = [
                "slam2d",
                "--log",
                str(log),
                "--relations",
                str(relations / f"{name}.relations"),
            ]
            if cli_main([*argv, "--out", str(out), "--no-progress", *args.overrides]) != 0:
                rows.append(f"| {name} | failed |")
                continue
        if not (out / "metrics.json").exists():
            continue
        m = json.loads((out / "metrics.json").read_text())
        mean, std = m["relations_trans_mean_m"], m["relations_trans_std_m"]
        rot = m["relations_rot_mean_deg"]
        gm_mean, gm_std = GRAPH_MAPPING.get(name, (float("nan"), float("nan")))
        met = mean <= gm_mean and std <= gm_std and rot <= ROTATION_TARGET_DEG
        rows.append(
            f"| {name} | {m['n_scans']} | {m['scans_per_second']:.0f} | "
            f"{int(m['relations_n_relations'])} | {mean:.3f} ± {std:.3f} | "
            f"{rot:.2f} ± {m['relations_rot_std_deg']:.2f} | {gm_mean:.3f} ± {gm_std:.3f} | "
            f"{m['n_loop_closures']} | {m.get('n_wheel_slips', '—')} | "
            f"{m.get('n_scans_out_of_order', '—')} | {'yes' if met else 'no'} |"
        )
    print(
        "| log | scans | scans/s | relations | ours: trans mean ± std (m) | rot mean ± std (°) | "
        "graph mapping (published, m) | loops | wheel slips | scans out of order | target |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    print("\n".join(rows))
    return 0


# log stem -> (relations file under the data root, seconds the relations' clock is ahead of the
# log's, match tolerance in s). Intel's offset: at it, 393 of the relations' 1791 timestamps lie
# within 6 ms of a scan of the corrected log (by chance one would expect about 3); the jitter
# between the two clocks' stamps of one scan is up to about 5 ms
PUBLISHED = {"intel": ("relations/intel.relations", 976052857.3372, 0.005)}


def _published(log: Path, runs: list[tuple[str, Path]]) -> list[str]:
    """Table rows: each run's relations error on the published relations of ``log``."""
    name = log.name.split("-corrected")[0]
    rel_path = data_path(PUBLISHED[name][0]) if name in PUBLISHED else None
    if rel_path is None:
        return []
    _, offset, tol = PUBLISHED[name]
    relations = read_relations(rel_path)
    scans = read_scan_log(log).scans
    base = scan_times(scans)  # the time base of trajectory.tum (indices where times go back)
    logged = [scan for scan in scans if scan.logged_pose is not None]
    rows = []
    for label, out in [("reference (the log's poses)", None), *runs]:
        if out is None:
            trajectory = on_scan_clock(logged, np.array([s.logged_pose for s in logged]))
        elif (out / "trajectory.tum").exists():
            est = read_trajectory(out / "trajectory.tum")
            idx = np.searchsorted(base, est.timestamps).clip(0, len(base) - 1)
            trajectory = on_scan_clock([scans[i] for i in idx], est.poses)
        else:
            continue
        try:
            r = relations_metric(
                trajectory,
                relations.t1 - offset,
                relations.t2 - offset,
                relations.delta,
                time_tolerance_s=tol,
            )
        except AdaptiveSlamError as exc:
            rows.append(f"| {name} | {label} | {exc} |")
            continue
        rows.append(
            f"| {name} | {label} | {r.n_relations} | {r.trans_mean_m:.3f} ± {r.trans_std_m:.3f} | "
            f"{r.rot_mean_deg:.2f} ± {r.rot_std_deg:.2f} |"
        )
    return rows


def _run(log: Path, mode: str, out: Path, overrides: list[str], read_only: bool) -> dict | None:
    """One slam2d run's metrics (``None``: not there in read-only mode; ``error``: it failed)."""
    if not read_only:
        argv = ["slam2d", "--log", str(log), "--reference", "log", "--out", str(out)]
        if cli_main([*argv, "--no-progress", *MODES[mode], *overrides]) != 0:
            return {"error": True}
    if not (out / "metrics.json").exists():
        return None
    return dict(json.loads((out / "metrics.json").read_text()))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--out", default="outputs/bench_carmen")
    parser.add_argument("--modes", default="scan2scan,scan2map,scan2map_lc")
    parser.add_argument("--logs", default="", help="comma-separated log stems (default: all)")
    parser.add_argument(
        "--repeat-voxels",
        default="",
        help="comma-separated local-map voxel sizes (m) of extra scan-to-map runs: the decisions "
        "are chaotic, so a change is judged over several slightly different runs",
    )
    parser.add_argument(
        "--table-only", action="store_true", help="print the table of the runs already in --out"
    )
    parser.add_argument(
        "--raw", action="store_true", help="the raw logs with odometry, against graph mapping"
    )
    parser.add_argument("overrides", nargs="*", help="slam2d config overrides for every run")
    args = parser.parse_args()
    if args.raw:
        return _raw(args)
    logs = carmen_logs(args.logs)
    if logs is None:
        print("shared data not found: set ADAPTIVE_SLAM_DATA", file=sys.stderr)
        return 1
    voxels = [v for v in args.repeat_voxels.split(",") if v]
    rows = []
    repeats: list[tuple[str, str, list[dict | None]]] = []
    published: list[str] = []
    for log in logs:
        name = log.name.split("-corrected")[0]
        run_dirs: list[tuple[str, Path]] = []
        for mode in args.modes.split(","):
            base = Path(args.out) / name / mode
            m = _run(log, mode, base, args.overrides, args.table_only)
            if m is not None:
                rows.append({**m, "log": name, "mode": mode})
            run_dirs += [(mode, base)]
            run_dirs += [(f"{mode}_voxel{v}", base.parent / f"{mode}_voxel{v}") for v in voxels]
            if voxels and mode != "scan2scan":  # scan-to-scan has no local map
                runs = [m]
                for v in voxels:
                    extra = [*args.overrides, f"slam.tracking.local_map_voxel_m={v}"]
                    out = base.parent / f"{mode}_voxel{v}"
                    runs.append(_run(log, mode, out, extra, args.table_only))
                if any(r is not None for r in runs[1:]):
                    repeats.append((name, mode, runs))
        published += _published(log, run_dirs)
    print(
        "| log | mode | scans | scans/s | ATE RMSE (m) | RPE trans (m) | RPE rot (°) | "
        "rel. trans mean ± std (m) | rel. rot mean (°) | bad steps | loops | wrong loops | "
        "revisits beyond radius | fallbacks |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        if r.get("error"):
            print(f"| {r['log']} | {r['mode']} | failed |")
            continue
        print(
            f"| {r['log']} | {r['mode']} | {r['n_scans']} | {r['scans_per_second']:.0f} | "
            f"{r['ate_rmse_m']:.3f} | {r['rpe_trans_rmse_m']:.3f} | {r['rpe_rot_rmse_deg']:.2f} | "
            f"{r['relations_trans_mean_m']:.3f} ± {r['relations_trans_std_m']:.3f} | "
            f"{r['relations_rot_mean_deg']:.2f} | {r.get('rpe_bad_steps', '—')} | "
            f"{r['n_loop_closures']} | {r.get('loops_wrong', '—')} | "
            f"{r.get('revisits_beyond_search_radius', '—')} / {r.get('revisits', '—')} | "
            f"{r['n_fallbacks']} |"
        )
    if repeats:
        print(f"\nRuns with the local map at 0.05 m (default) / {' / '.join(voxels)} m:\n")
        print("| log | mode | ATE RMSE (m) | bad steps | wrong loops |")
        print("|---|---|---|---|---|")
        for name, mode, runs in repeats:
            cells = []
            columns = (("ate_rmse_m", "{:.3f}"), ("rpe_bad_steps", "{}"), ("loops_wrong", "{}"))
            for key, fmt in columns:
                values = [
                    "—" if r is None or r.get("error") else fmt.format(r.get(key, "—"))
                    for r in runs
                ]
                cells.append(" / ".join(values))
            print(f"| {name} | {mode} | {' | '.join(cells)} |")
    if published:
        print("\nOn the published relations (Kümmerle et al. 2009) whose two scans the log kept:\n")
        print("| log | run | relations | trans mean ± std (m) | rot mean ± std (°) |")
        print("|---|---|---|---|---|")
        print("\n".join(published))
    summary = Path(args.out) / "summary.json"
    summary.parent.mkdir(parents=True, exist_ok=True)
    summary.write_text(json.dumps(rows, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
