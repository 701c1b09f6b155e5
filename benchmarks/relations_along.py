"""Where along a log the relations error comes from: one slam2d run, every relation's error placed
on the trajectory, and the tracker's decisions around the worst ones.

Runs the 2D SLAM in-process on one log with the command's own config (``conf/slam2d.yaml`` and the
given ``key=value`` overrides), keeping for every scan its tracked pose (before the pose graph
moves it), whether the correlative fallback was used, the inlier ratio, and the disagreement
between the odometry increment and the matched increment (a wheel slip or a wrong match). Prints:

- the relations error in time bins along the log (count, mean, std, max) — where the spread is;
- the worst relations with their scans, time gap, error, and what happened between their two
  scans (fallbacks, loop closures, the largest odometry-vs-match disagreement);
- the share of the error variance carried by the worst 1 %, 5 % of relations.

and writes ``OUT/relations_along.png`` (error along time; the trajectory coloured by the error of
the relations that start there) and ``OUT/relations_along.json`` (every relation's error). Usage::

    python benchmarks/relations_along.py --log ../shared/data/raw2d/intel.clf.gz \\
        --relations ../shared/data/relations/intel.relations --out outputs/along_intel \\
        [--worst 20] [--bin-s 100] [key=value ...]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from adaptive_slam.cli import _compose, load_log
from adaptive_slam.config_build import build_dataclass
from adaptive_slam.datasets import read_relations
from adaptive_slam.datasets.log import on_scan_clock
from adaptive_slam.geometry import se2
from adaptive_slam.metrics import relations_metric
from adaptive_slam.slam2d.config import Slam2DCommandConfig
from adaptive_slam.slam2d.slam import Slam2D


def _run(cfg: Any) -> dict[str, Any]:
    scan_log = load_log(cfg.log, interpolate_odometry=cfg.interpolate_odometry)
    slam = Slam2D(cfg.slam)
    rows: list[dict[str, Any]] = []
    start = time.perf_counter()
    for scan in scan_log.scans:
        tracked = slam.track(scan)
        result = slam.commit(tracked)
        if result.skipped:
            continue
        stats = result.stats
        rows.append(
            {
                "scan": scan,
                "tracked": tracked.pose.copy(),
                "committed": np.asarray(result.pose, dtype=float).copy(),
                "fallback": bool(stats.get("fallback", False)),
                "inlier_ratio": float(stats.get("inlier_ratio", 1.0)),
                "loop_closed": bool(stats.get("loop_closed", False)),
                "keyframe": bool(stats.get("is_keyframe", False)),
            }
        )
    seconds = time.perf_counter() - start
    scans = [r["scan"] for r in rows]
    est = slam.trajectory()
    # odometry increment vs tracked increment, per scan (NaN without odometry)
    slip_m = np.full(len(rows), np.nan)
    slip_deg = np.full(len(rows), np.nan)
    for i in range(1, len(rows)):
        o0, o1 = scans[i - 1].odometry, scans[i].odometry
        if o0 is None or o1 is None:
            continue
        d_odom = se2.between(np.asarray(o0), np.asarray(o1))
        # from the previous scan as committed (a keyframe's pose after the graph moved it)
        d_track = se2.between(rows[i - 1]["committed"], rows[i]["tracked"])
        e = se2.between(d_odom, d_track)
        slip_m[i], slip_deg[i] = np.hypot(e[0], e[1]), abs(np.degrees(e[2]))
    jump = [
        float(np.hypot(*(r["committed"][:2] - r["tracked"][:2]))) if r["loop_closed"] else 0.0
        for r in rows
    ]
    return {
        "jump_m": np.array(jump),
        "slam": slam,
        "rows": rows,
        "scans": scans,
        "poses": est.poses,
        "slip_m": slip_m,
        "slip_deg": slip_deg,
        "seconds": seconds,
        "n_log": len(scan_log),
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--log", required=True)
    parser.add_argument("--relations", required=True)
    parser.add_argument("--out", required=True)
    parser.add_argument("--worst", type=int, default=20)
    parser.add_argument("--bin-s", type=float, default=100.0)
    parser.add_argument("overrides", nargs="*")
    args = parser.parse_args()
    overrides = [f"log={json.dumps(args.log)}", *args.overrides]
    cfg = build_dataclass(Slam2DCommandConfig, _compose("slam2d", overrides))
    relations = read_relations(args.relations)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    run = _run(cfg)
    scans, poses, rows = run["scans"], run["poses"], run["rows"]
    traj = on_scan_clock(scans, poses)
    rel = relations_metric(traj, relations.t1, relations.t2, relations.delta, time_tolerance_s=1e-3)
    times = np.array([s.timestamp for s in scans])
    index_of = {float(t): i for i, t in enumerate(times)}
    t1 = np.asarray(relations.t1)[rel.matched]
    t2 = np.asarray(relations.t2)[rel.matched]
    err, rot = rel.trans_errors_m, rel.rot_errors_deg
    i1 = np.array([index_of.get(float(t), -1) for t in t1])
    i2 = np.array([index_of.get(float(t), -1) for t in t2])
    if np.any(i1 < 0) or np.any(i2 < 0):  # tolerance-matched: the nearest scan
        i1 = np.abs(times[None, :] - t1[:, None]).argmin(axis=1)
        i2 = np.abs(times[None, :] - t2[:, None]).argmin(axis=1)
    c = run["slam"].counters
    print(
        f"{Path(args.log).name}: {run['n_log']} scans in {run['seconds']:.0f} s "
        f"({run['n_log'] / run['seconds']:.0f} scans/s); {rel.n_relations} relations: "
        f"{rel.trans_mean_m:.3f} ± {rel.trans_std_m:.3f} m, {rel.rot_mean_deg:.2f} ± "
        f"{rel.rot_std_deg:.2f}°; fallbacks used {c['n_fallbacks_used']}, loops "
        f"{c['n_loop_closures']}, loop rejected {c['n_loop_rejected']}, "
        f"pruned {c['n_loop_pruned']}, ambiguous {c['n_loop_ambiguous']}"
    )
    sq = np.sort(err**2)[::-1]
    for share in (0.01, 0.05):
        k = max(1, int(round(share * len(sq))))
        print(f"worst {share:.0%} ({k}) of relations carry {sq[:k].sum() / sq.sum():.0%} of Σε²")
    ok = err[err < np.percentile(err, 95)]
    print(f"without the worst 5 %: {ok.mean():.3f} ± {ok.std():.3f} m")
    t0 = times.min()
    lo = np.minimum(t1, t2) - t0
    print(f"\nRelations by the time of their earlier scan ({args.bin_s:.0f} s bins):\n")
    print("| from (s) | relations | mean (m) | std (m) | max (m) | rot mean (°) |")
    print("|---|---|---|---|---|---|")
    for b in range(int(lo.max() // args.bin_s) + 1):
        m = (lo >= b * args.bin_s) & (lo < (b + 1) * args.bin_s)
        if m.any():
            print(
                f"| {b * args.bin_s:.0f} | {m.sum()} | {err[m].mean():.3f} | {err[m].std():.3f} | "
                f"{err[m].max():.3f} | {rot[m].mean():.2f} |"
            )
    fb = np.array([r["fallback"] for r in rows])
    lc = np.array([r["loop_closed"] for r in rows])
    ir = np.array([r["inlier_ratio"] for r in rows])
    slip_m, slip_deg = run["slip_m"], run["slip_deg"]
    jump = run["jump_m"]
    print("\nLoop closures that moved their keyframe by more than 0.2 m (scan: metres):")
    print(", ".join(f"{scans[i].index}: {jump[i]:.2f}" for i in np.flatnonzero(jump > 0.2)))
    print(f"\nThe {args.worst} worst relations (scans a -> b; between them):\n")
    print(
        "| scan a | scan b | t_a (s) | gap (s) | error (m) | rot (°) | fallbacks | loops | "
        "largest loop move (m) at scan | min inlier | max odom-vs-match (m / °) at scan |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for k in np.argsort(err)[::-1][: args.worst]:
        a, b = sorted((int(i1[k]), int(i2[k])))
        seg = slice(a + 1, b + 1)
        sm = np.nan_to_num(slip_m[seg], nan=0.0)
        j = a + 1 + int(np.argmax(sm)) if len(sm) else a
        jl = a + 1 + int(np.argmax(jump[seg])) if b > a else a
        print(
            f"| {scans[a].index} | {scans[b].index} | {times[a] - t0:.1f} | "
            f"{times[b] - times[a]:.1f} | {err[k]:.3f} | {rot[k]:.2f} | {fb[seg].sum()} | "
            f"{lc[seg].sum()} | {jump[jl]:.2f} at {scans[jl].index} | {ir[a : b + 1].min():.2f} | "
            f"{np.nan_to_num(slip_m[j]):.3f} / {np.nan_to_num(slip_deg[j]):.2f} at "
            f"{scans[j].index} |"
        )
    record = {
        "log": args.log,
        "overrides": args.overrides,
        "summary": rel.to_dict(),
        "relations": [
            {
                "scan_a": int(scans[a].index),
                "scan_b": int(scans[b].index),
                "t_a": float(ta),
                "t_b": float(tb),
                "trans_m": float(e),
                "rot_deg": float(r),
            }
            for a, b, ta, tb, e, r in zip(i1, i2, t1, t2, err, rot, strict=True)
        ],
        "slip_m": [None if not np.isfinite(v) else float(v) for v in slip_m],
    }
    (out / "relations_along.json").write_text(json.dumps(record))
    _figure(
        out / "relations_along.png", Path(args.log).name, times - t0, poses, lo, err, i1, slip_m
    )
    print(f"\nwrote {out / 'relations_along.png'}, {out / 'relations_along.json'}")
    return 0


def _figure(
    path: Path, name: str, t: Any, poses: Any, lo: Any, err: Any, i1: Any, slip: Any
) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(14, 6))
    ax1.semilogy(lo, np.maximum(err, 1e-4), ".", ms=3, label="relation error (m)")
    ax1.semilogy(
        t,
        np.maximum(np.nan_to_num(slip), 1e-4),
        "-",
        lw=0.4,
        alpha=0.5,
        label="odometry vs match per scan (m)",
    )
    ax1.set_xlabel("time of the relation's earlier scan (s)")
    ax1.set_ylabel("m")
    ax1.legend(loc="upper left")
    ax1.set_title(f"{name}: relations error along the log")
    ax2.plot(poses[:, 0], poses[:, 1], "-", color="0.8", lw=0.5)
    order = np.argsort(err)
    sc = ax2.scatter(
        poses[i1[order], 0],
        poses[i1[order], 1],
        c=err[order],
        s=6,
        cmap="inferno_r",
        vmin=0,
        vmax=max(0.1, float(np.percentile(err, 99))),
    )
    fig.colorbar(sc, ax=ax2, label="relation error (m), at its first scan")
    ax2.set_aspect("equal")
    ax2.set_title("estimated trajectory")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    sys.exit(main())
