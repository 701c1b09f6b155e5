"""Benchmark: the registration engines of the 3D front-end on the same laps.

Localizes the first ``--scans`` scans of lap 0 of the default IMS race (seed 0; lap 0 has 993
scans; it starts on a walled straight at 49 m/s and brakes to 45 m/s within the first 70 m) with
each engine under each static configuration, and reports how far each got before the 3 m
failure, its maximum error and its registration time; with BENCHMARKS.md section 5's sweep
it is the measurement behind the front-end's default engine (GICP) and the others being
options. Usage::

    python benchmarks/engines.py [--scans 300] [--engines gicp p2pl p2pl_p2p ...]
        [--configs initial_tuned conservative]
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np

from adaptive_slam.apps.race_laps import run_laps
from adaptive_slam.envs.race import load_frontend
from adaptive_slam.lidar.race_scenario import RaceScenario, ScenarioConfig
from adaptive_slam.lidar.registration import ENGINES


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--scans", type=int, default=300)
    parser.add_argument("--engines", nargs="+", default=list(ENGINES), choices=ENGINES)
    parser.add_argument("--configs", nargs="+", default=["initial_tuned", "conservative"])
    args = parser.parse_args()
    scenario = RaceScenario(ScenarioConfig())
    print(
        "| configuration | engine | scans localized | failed at [m] | max error [m] "
        "| ICP ms mean | iterations mean | wall [s] |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for config in args.configs:
        for engine in args.engines:
            frontend = dataclasses.replace(load_frontend(config), engine=engine)
            start = time.perf_counter()
            rows, records, _, _ = run_laps(scenario, frontend, 1, 0, max_scans=args.scans)
            wall = time.perf_counter() - start
            err = np.array([r["position_error_m"] for r in rows])
            fail = records[0].first_failure_m
            print(
                f"| {config} | {engine} | {len(rows)} | "
                f"{'—' if fail is None else f'{fail:.0f}'} | {err.max():.2f} | "
                f"{np.mean([r['icp_time_ms'] for r in rows]):.2f} | "
                f"{np.mean([r['iterations'] for r in rows]):.1f} | {wall:.0f} |",
                flush=True,
            )


if __name__ == "__main__":
    main()
