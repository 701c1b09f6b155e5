"""Calibrate the front-end's deterministic compute-cost model against wall time.

    python benchmarks/frontend_cost.py outputs/static/*/scans.csv

Fits ``time_ms ≈ a·n_down·iterations + b·(submap points rebuilt) + c·n_raw + d`` by least
squares over the per-scan CSVs of ``adaptive-slam localize`` runs (the whole per-scan time: feature
stage, de-skew, downsampling, submap rebuild, score, registration), prints the coefficients, the
fit quality per file and the mean modelled vs measured ms. The coefficients are the defaults of
``adaptive_slam.lidar.localizer.CostModel``; the reward's ICP-time term reads this modelled time,
so a run's reward does not depend on the machine's load.
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

import numpy as np


def load(path: Path) -> np.ndarray:
    rows = []
    with open(path, newline="") as fh:
        for r in csv.DictReader(fh):
            if r.get("skipped") == "True" or not r.get("iterations"):
                continue
            rebuilt = float(r["n_submap"]) if r.get("map_updated") == "True" else 0.0
            rows.append(
                [
                    float(r["n_down"]) * max(float(r["iterations"]), 1.0),
                    rebuilt,
                    float(r["n_raw"]),
                    1.0,
                    float(r["time_ms"]),
                ]
            )
    return np.asarray(rows)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("csv", nargs="+", type=Path)
    args = ap.parse_args()
    data = {p: load(p) for p in args.csv}
    allrows = np.concatenate(list(data.values()))
    x, y = allrows[:, :4], allrows[:, 4]
    coef, *_ = np.linalg.lstsq(x, y, rcond=None)
    names = ("ms_per_point_iter", "ms_per_map_point", "ms_per_raw_point", "ms_fixed")
    for n, c in zip(names, coef, strict=True):
        print(f"{n} = {c:.3e}")
    pred = x @ coef
    r2 = 1 - np.sum((y - pred) ** 2) / np.sum((y - y.mean()) ** 2)
    print(f"all: n={len(y)} R²={r2:.3f} measured {y.mean():.1f} ms, modelled {pred.mean():.1f} ms")
    for p, d in data.items():
        pr = d[:, :4] @ coef
        print(f"{p}: measured {d[:, 4].mean():.1f} ms, modelled {pr.mean():.1f} ms")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
