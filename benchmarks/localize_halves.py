"""Benchmark: localization on a saved map, on the shared raw logs (issue 18 C).

For each raw log (``../shared/data/raw2d/``: real scans, real wheel odometry) the first half of
its scans is mapped with ``adaptive-slam slam2d``'s defaults (scan-to-map, loop closure, the
odometry on) and the map written as the command writes it (``map.npy`` in a temporary folder,
read back with ``read_saved_map``, as ``--localize-on DIR`` does); the second half is then
localized on that map (the saved map unchanged), starting from the mapping run's last pose
— the robot drives on, where it was. The localized half is scored on the published relations
(Kümmerle et al. 2009) whose two scans both lie in it — its final trajectory (what
``trajectory.tum`` holds) and its online one — next to the SLAM of the whole log on the same
relations (what mapping the second half together with the first gives) and the SLAM of the
localized half alone (the same scans without the map). ``--reverse`` maps the second half and
localizes the first, from its pose in the mapped half's frame by the whole-log SLAM; with
``--kidnapped`` the localizer is given the map origin and must find itself with
``global_search``.

Usage::

    python benchmarks/localize_halves.py [--logs intel fr079 aces] [--reverse] [--kidnapped]
        [--start-offset DX DY DTHETA]
        [--json outputs/localize_halves.json] [key=value ...]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
RAW = ROOT / ".." / "shared" / "data" / "raw2d"
RELATIONS = ROOT / ".." / "shared" / "data" / "relations"


@dataclass
class HalfResult:
    log: str
    n_map_scans: int
    n_localized_scans: int
    n_relations: int
    map_points: int
    localized: dict[str, float]
    online: dict[str, float]
    whole_slam: dict[str, float]
    half_slam: dict[str, float]
    inlier_ratio_min: float
    inlier_ratio_mean: float
    kept_prediction: int
    correlative_used: int
    seconds_map: float
    seconds_localize: float
    kidnapped: bool


_KEYS = ("trans_mean_m", "trans_std_m", "rot_mean_deg", "rot_std_deg", "n_relations")


def _stats(rel: Any) -> dict[str, float]:
    d = rel.to_dict()
    return {k: float(d[k]) for k in _KEYS}


def run_log(
    name: str,
    overrides: list[str],
    kidnapped: bool,
    reverse: bool = False,
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0),
) -> HalfResult:
    from adaptive_slam.cli import _compose, load_log
    from adaptive_slam.config_build import build_dataclass
    from adaptive_slam.datasets import Relations, ScanLog, read_relations
    from adaptive_slam.datasets.log import on_scan_clock
    from adaptive_slam.geometry import se2
    from adaptive_slam.metrics import relations_metric
    from adaptive_slam.slam2d.config import Slam2DCommandConfig
    from adaptive_slam.slam2d.localize_map import final_poses, localize_log, read_saved_map
    from adaptive_slam.slam2d.run import resolve_odometry, run_slam2d, write_outputs

    path = RAW / f"{name}.clf.gz"
    cfg = build_dataclass(
        Slam2DCommandConfig, _compose("slam2d", [f"log={json.dumps(str(path))}", *overrides])
    )
    log = load_log(cfg.log, interpolate_odometry=cfg.interpolate_odometry)
    config = resolve_odometry(cfg.slam, log)
    rel = read_relations(RELATIONS / f"{name}.relations")
    half = len(log) // 2
    first = ScanLog(log.scans[:half], log.path)
    second = ScanLog(log.scans[half:], log.path)
    if reverse:  # map the second half, localize the first on it
        first, second = second, first

    # the relations whose two scans are both in the second half
    stamps = np.sort(np.array([s.timestamp for s in second.scans], dtype=float))

    def inside(t: np.ndarray) -> np.ndarray:
        i = np.clip(np.searchsorted(stamps, t), 1, len(stamps) - 1)
        return np.minimum(np.abs(stamps[i] - t), np.abs(stamps[i - 1] - t)) <= 1e-3

    keep = inside(rel.t1) & inside(rel.t2)
    t1, t2, delta = rel.t1[keep], rel.t2[keep], rel.delta[keep]

    start = time.perf_counter()
    mapping = run_slam2d(first, config, progress=False)
    seconds_map = time.perf_counter() - start
    with tempfile.TemporaryDirectory() as tmp:
        write_outputs(mapping, tmp)
        map_points = read_saved_map(tmp)
    whole = run_slam2d(log, config, progress=False, relations=Relations(t1, t2, delta))
    if kidnapped:
        initial = np.zeros(3)
    elif reverse:  # the first scan's pose in the mapped half's frame, from the whole-log SLAM
        tw, w = whole.trajectory.timestamps, whole.trajectory.poses
        at = [int(np.argmin(np.abs(tw - log.scans[i].timestamp))) for i in (half, 0)]
        initial = se2.between(w[at[0]], w[at[1]])
    else:
        initial = mapping.trajectory.poses[-1]
    if not kidnapped:  # --start-offset: the start moved in its own frame (sensitivity)
        initial = se2.compose(initial, np.array(offset, dtype=float))
    start = time.perf_counter()
    used, poses, loc, results = localize_log(
        second,
        map_points,
        config,
        initial,
        global_search=kidnapped,
        min_inlier_ratio=cfg.localization.min_inlier_ratio,
        recent_scans=cfg.localization.recent_scans,
        local_slam=cfg.localization.local_slam,
        anchor_sigmas=cfg.localization.anchor_sigmas,
    )
    seconds_loc = time.perf_counter() - start
    online = relations_metric(on_scan_clock(used, poses), t1, t2, delta)
    # the final trajectory (what trajectory.tum holds): with the local SLAM, the scans at their
    # keyframes' optimised poses; the map-only localizer's is its online one
    final_est = final_poses(loc)
    final = online
    if final_est is not None:
        final = relations_metric(on_scan_clock(used, final_est), t1, t2, delta)

    # the SLAM of the localized half alone: the same scans without the saved map
    alone = run_slam2d(second, config, progress=False, relations=Relations(t1, t2, delta))

    def rel_of(run: Any) -> dict[str, float]:
        return {
            k[len("relations_") :]: float(v)
            for k, v in run.metrics.items()
            if k.startswith("relations_") and k != "relations_source"
        }

    whole_rel, alone_rel = rel_of(whole), rel_of(alone)
    ratios = np.array([r.inlier_ratio for r in results], dtype=float)
    return HalfResult(
        log=name,
        n_map_scans=len(first),
        n_localized_scans=len(second),
        n_relations=int(keep.sum()),
        map_points=int(len(map_points)),
        localized=_stats(final),
        online=_stats(online),
        whole_slam={k: whole_rel[k] for k in _KEYS},
        half_slam={k: alone_rel[k] for k in _KEYS},
        inlier_ratio_min=float(np.nanmin(ratios)) if len(ratios) else float("nan"),
        inlier_ratio_mean=float(np.nanmean(ratios)) if len(ratios) else float("nan"),
        kept_prediction=int(loc.counters["n_prediction_kept"]),
        correlative_used=int(loc.counters["n_correlative_used"]),
        seconds_map=seconds_map,
        seconds_localize=seconds_loc,
        kidnapped=kidnapped,
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--logs", nargs="+", default=["intel", "fr079", "aces"])
    parser.add_argument(
        "--kidnapped", action="store_true", help="start at the map origin, global search"
    )
    parser.add_argument(
        "--reverse",
        action="store_true",
        help="map the second half, localize the first (start from the whole-log SLAM's pose)",
    )
    parser.add_argument(
        "--start-offset",
        type=float,
        nargs=3,
        default=(0.0, 0.0, 0.0),
        metavar=("DX", "DY", "DTHETA"),
        help="move the known start by [m, m, rad] in its own frame (not with --kidnapped)",
    )
    parser.add_argument("--json", type=Path, default=None)
    parser.add_argument("overrides", nargs="*", help="key=value of conf/slam2d.yaml")
    args = parser.parse_args(argv)
    for name in args.logs:
        if (
            not (RAW / f"{name}.clf.gz").is_file()
            or not (RELATIONS / f"{name}.relations").is_file()
        ):
            print(
                f"localize_halves: no {name}.clf.gz / {name}.relations under ../shared/data",
                file=sys.stderr,
            )
            return 2
    rows = [
        run_log(name, args.overrides, args.kidnapped, args.reverse, tuple(args.start_offset))
        for name in args.logs
    ]
    print(
        "| log | mapped scans | localized scans | relations in the 2nd half "
        "| localized: trans mean ± std [m] | rot mean [°] | online: trans mean ± std [m] "
        "| SLAM of the whole log, same relations [m] | rot mean [°] "
        "| SLAM of the localized half alone [m] | inlier ratio on the map, mean / min "
        "| scans kept at odometry | correlative searches | localize scans/s |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        a, b, o, h = r.localized, r.whole_slam, r.online, r.half_slam
        print(
            f"| {r.log} | {r.n_map_scans} | {r.n_localized_scans} | {int(a['n_relations'])} "
            f"| {a['trans_mean_m']:.3f} ± {a['trans_std_m']:.3f} | {a['rot_mean_deg']:.2f} "
            f"| {o['trans_mean_m']:.3f} ± {o['trans_std_m']:.3f} "
            f"| {b['trans_mean_m']:.3f} ± {b['trans_std_m']:.3f} | {b['rot_mean_deg']:.2f} "
            f"| {h['trans_mean_m']:.3f} ± {h['trans_std_m']:.3f} "
            f"| {r.inlier_ratio_mean:.3f} / {r.inlier_ratio_min:.2f} "
            f"| {r.kept_prediction} | {r.correlative_used} "
            f"| {r.n_localized_scans / r.seconds_localize:.0f} |"
        )
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps([r.__dict__ for r in rows], indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
