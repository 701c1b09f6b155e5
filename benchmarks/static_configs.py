"""The racing paper's static baseline: localize N laps per track with each named static
front-end configuration through ``adaptive-slam localize`` and tabulate failures and compute.

    python benchmarks/static_configs.py --laps 5 --tracks IMS Norisring Oschersleben \
        BrandsHatch MoscowRaceway --configs initial_tuned conservative --out outputs/static

Each run writes its own folder (``OUT/<track>-<config>``, the command's usual outputs); the table
(markdown) goes to stdout and ``OUT/table.md``. Existing ``metrics.json`` files are reused unless
``--force``, so an interrupted sweep resumes.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path


def run_one(
    track: str, config: str, laps: int, seed: int, out: Path, force: bool, engine: str | None = None
) -> dict:
    folder = out / f"{track}-{config}"
    metrics = folder / "metrics.json"
    if metrics.exists() and not force:
        return json.loads(metrics.read_text())
    cmd = [
        sys.executable,
        "-m",
        "adaptive_slam",
        "localize",
        "--track",
        track,
        "--laps",
        str(laps),
        "--seed",
        str(seed),
        "--params",
        config,
        "--out",
        str(folder),
        *([f"frontend.engine={engine}"] if engine else []),
        "--no-progress",
    ]
    start = time.perf_counter()
    subprocess.run(cmd, check=True)
    data = json.loads(metrics.read_text())
    data["wall_s"] = time.perf_counter() - start
    metrics.write_text(json.dumps(data, indent=2))
    return data


def with_model_cost(data: dict, folder: Path) -> dict:
    data = dict(data)
    data["compute_cost_mean"] = modelled_cost(folder / "scans.csv")
    return data


def modelled_cost(scans_csv: Path) -> float:
    """Mean compute cost of a run with the current ``CostModel`` (recomputed from the per-scan
    CSV, so runs made before a recalibration stay comparable)."""
    import csv

    from adaptive_slam.lidar.localizer import CostModel

    model, costs = CostModel(), []
    with open(scans_csv, newline="") as fh:
        for r in csv.DictReader(fh):
            if r.get("skipped") == "True" or not r.get("iterations"):
                continue
            rebuilt = int(float(r["n_submap"])) if r.get("map_updated") == "True" else 0
            costs.append(
                model(
                    int(float(r["n_raw"])),
                    int(float(r["n_down"])),
                    int(float(r["iterations"])),
                    rebuilt,
                )
            )
    return sum(costs) / max(len(costs), 1)


def table(rows: list[dict]) -> str:
    head = (
        "| track | configuration | failed laps | first failures [m] | mean error [m] | "
        "ICP ms mean | ICP ms p95 | compute [model ms] | scans | laps/min |\n"
        "|---|---|---|---|---|---|---|---|---|---|\n"
    )
    lines = []
    for r in rows:
        fails = [f"{p['first_failure_m']:.0f}" for p in r["per_lap"] if p["failed"]]
        lpm = r["laps"] / (r["wall_s"] / 60.0) if r.get("wall_s") else float("nan")
        lines.append(
            f"| {r['track']} | {r['params']} | {r['failed_laps']}/{r['laps']} | "
            f"{', '.join(fails) or '—'} | {r['mean_position_error_m']:.2f} | "
            f"{r['icp_time_ms_mean']:.1f} | {r['icp_time_ms_p95']:.1f} | "
            f"{r['compute_cost_mean']:.1f} | {r['n_scans']} | {lpm:.2f} |"
        )
    return head + "\n".join(lines) + "\n"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--tracks", nargs="+", default=["IMS"])
    ap.add_argument("--configs", nargs="+", default=["initial_tuned", "conservative"])
    ap.add_argument("--laps", type=int, default=5)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=Path("outputs/static"))
    ap.add_argument("--force", action="store_true")
    ap.add_argument("--engine", default=None, help="registration engine (default: the files')")
    args = ap.parse_args()
    rows = []
    for track in args.tracks:
        for config in args.configs:
            data = run_one(track, config, args.laps, args.seed, args.out, args.force, args.engine)
            rows.append(with_model_cost(data, args.out / f"{track}-{config}"))
            text = table(rows)
            args.out.mkdir(parents=True, exist_ok=True)
            (args.out / "table.md").write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
