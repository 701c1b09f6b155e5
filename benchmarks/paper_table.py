"""Tabulate the racing paper's experiment (``experiment=racing_paper`` runs) as in BENCHMARKS.md.

One row per run directory (``adaptive-slam train`` output: ``episodes.csv``, ``steps.csv``, and
``summary.json`` when the run ended): laps (episodes) finished, failed laps overall and in the
first / second half, the median distance reached in a failed lap, mean compute (model-ms),
mean ICP ms, gradient steps, and the final parameters. A run still going is tabulated as far
as it got. Usage::

    python benchmarks/paper_table.py outputs/paper/initial_tuned outputs/paper/conservative \
        outputs/paper/sac_c outputs/paper/sac_eigen
"""

from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path

import numpy as np


def _rows(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as handle:
        return list(csv.DictReader(handle))


def _float(value: str) -> float:
    try:
        return float(value)
    except ValueError:
        return float("nan")


def summarize(run: Path) -> dict[str, object]:
    episodes = [e for e in _rows(run / "episodes.csv") if e.get("complete", "1") == "1"]
    steps = _rows(run / "steps.csv")
    failed = [e["failed"] == "1" for e in episodes]
    half = len(failed) // 2
    fail_dist = [_float(e["first_failure_distance_m"]) for e in episodes if e["failed"] == "1"]
    summary = {}
    if (run / "summary.json").exists():
        summary = json.loads((run / "summary.json").read_text())
    compute = [_float(r["stats.compute_cost"]) for r in steps]
    icp = [_float(r["stats.icp_time_ms"]) for r in steps]
    return {
        "run": run.name,
        "laps": len(episodes),
        "failed": sum(failed),
        "failed_first_half": sum(failed[:half]),
        "failed_second_half": sum(failed[half:]),
        "median_failure_distance_m": float(np.nanmedian(fail_dist)) if fail_dist else None,
        "scans": len(steps),
        "compute_model_ms": float(np.nanmean(compute)) if compute else None,
        "icp_ms": float(np.nanmean(icp)) if icp else None,
        "grad_steps": int(_float(steps[-1].get("grad_steps", "0") or "0")) if steps else 0,
        "wall_s": summary.get("wall_time_s"),
        "finished": bool(summary),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("runs", nargs="+", type=Path)
    args = parser.parse_args()
    print(
        "| run | laps | failed | failed in laps 1–10 / 11–20 | median failure distance [m] "
        "| scans | compute [model ms] | ICP ms | gradient steps | wall [s] |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    for run in args.runs:
        if not (run / "episodes.csv").exists():
            print(f"| {run.name} (no episode yet) |" + " |" * 9)
            continue
        s = summarize(run)
        dist = s["median_failure_distance_m"]
        wall = s["wall_s"]
        print(
            f"| {s['run']}{'' if s['finished'] else ' (running)'} | {s['laps']} | {s['failed']} | "
            f"{s['failed_first_half']} / {s['failed_second_half']} | "
            f"{'—' if dist is None else f'{dist:.0f}'} | {s['scans']} | "
            f"{s['compute_model_ms']:.1f} | {s['icp_ms']:.1f} | {s['grad_steps']} | "
            f"{'—' if wall is None else f'{wall:.0f}'} |"
        )


if __name__ == "__main__":
    main()
