"""The rule-based adaptive front-end (``adaptive_slam.lidar.switcher.RuleSwitcher``) against the
two static configurations it switches between, on the simulated race of ``adaptive-slam
localize`` (same world, drive, seeds and failure rule).

    python benchmarks/rule_switcher.py --track IMS --laps 5 --seed 0 \
        --rules none paper_min_ct:0.3 planar_cx:0.002 imu_accel:1.5 --out outputs/switcher

A rule is ``SIGNAL:THRESHOLD``, or several joined by ``+`` (heavy when any fires; e.g.
``imu_accel:1.5+planar_info_y:1``; ``imu_dv_gap`` / ``wheel_v_gap``: the along-track checks of
``lidar.along_track`` against the IMU / the simulated wheel-speed sensor); ``none`` = the light
configuration alone, ``static_heavy`` the heavy one alone. Each run writes
``OUT/<track>-<rule>/scans.csv`` and ``metrics.json``; the table (failed laps, median failure
distance, mean compute in model-ms, share of scans run heavy) goes to stdout and ``OUT/table.md``.
Existing runs are reused unless ``--force``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np


def compose_localize(overrides: list[str]) -> Any:
    """The checked config of ``adaptive-slam localize OVERRIDES`` (the command's own
    composition and schema)."""
    from adaptive_slam.cli import _compose
    from adaptive_slam.config_build import build_dataclass
    from adaptive_slam.lidar.localize_config import LocalizeCommandConfig

    return build_dataclass(LocalizeCommandConfig, _compose("localize", overrides))


def run_rule(
    track: str,
    rule: str,
    laps: int,
    seed: int,
    light: str,
    heavy: str,
    out: Path,
    force: bool,
    rate_limited: bool = False,
) -> dict[str, Any]:
    from adaptive_slam.apps.race_laps import run_laps
    from adaptive_slam.apps.race_report import lap_metrics, write_rows_csv
    from adaptive_slam.lidar.race_scenario import RaceScenario
    from adaptive_slam.lidar.switcher import RuleSwitcher
    from adaptive_slam.sim.imu import simulate_imu
    from adaptive_slam.sim.wheel_speed import simulate_wheel_speed

    folder = (
        out
        / f"{track}-{rule.replace(':', '_').replace('+', '_or_')}{'-rl' if rate_limited else ''}"
    )
    metrics_path = folder / "metrics.json"
    if metrics_path.exists() and not force:
        return dict(json.loads(metrics_path.read_text()))
    base = [f"scenario.track={track}", f"seed={seed}", f"laps={laps}", "progress=false"]
    light_cfg = compose_localize([*base, f"env/frontend@frontend={light}"])
    heavy_cfg = compose_localize([*base, f"env/frontend@frontend={heavy}"])
    start_cfg = heavy_cfg if rule == "static_heavy" else light_cfg
    scenario = RaceScenario(start_cfg.scenario)
    controller = None
    if rule != "static_heavy":
        parts = [r.partition(":") for r in rule.split("+")]
        signal, _, thr = parts[0]
        drive = scenario.drive(laps, seed)
        imu = simulate_imu(drive, rate_hz=100.0, rng=np.random.default_rng(seed + 31))
        # the car's wheel-speed sensor (sim.wheel_speed: scale error, slip, noise)
        wheel = simulate_wheel_speed(drive, rng=np.random.default_rng(seed + 6007))
        controller = RuleSwitcher(
            light=dict(light_cfg.frontend.params),
            heavy=dict(heavy_cfg.frontend.params),
            signal=signal,
            threshold=float(thr or 0.0),
            scan_times=drive.times,
            imu_times=imu.times,
            imu_acc_x=imu.acc[:, 0],
            rate_limited=rate_limited,
            also=tuple((name, float(t or 0.0)) for name, _, t in parts[1:]),
            wheel_times=wheel.times,
            wheel_speed=wheel.speed,
        )
    t0 = time.perf_counter()

    def progress(row: dict[str, Any]) -> None:  # a long run says how far it got (stderr)
        if row["index"] % 500 == 0:
            print(f"{folder.name}: scan {row['index']}, lap {row['lap']}", file=sys.stderr)

    rows, records, _, _ = run_laps(
        scenario, start_cfg.frontend, laps=laps, seed=seed, controller=controller, on_row=progress
    )
    metrics = lap_metrics(rows, records)
    fails = [r.first_failure_m for r in records if r.failed and r.first_failure_m is not None]
    metrics.update(
        track=track,
        rule=rule + (" (rate-limited)" if rate_limited else ""),
        wall_s=time.perf_counter() - t0,
        heavy_share=(controller.n_heavy / max(controller.n_scans, 1)) if controller else 1.0,
        median_failure_m=float(np.median(fails)) if fails else None,
    )
    folder.mkdir(parents=True, exist_ok=True)
    write_rows_csv(folder / "scans.csv", rows)
    metrics_path.write_text(json.dumps(metrics, indent=1))
    return metrics


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--track", default="IMS")
    ap.add_argument("--laps", type=int, default=5)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--light", default="initial_tuned")
    ap.add_argument("--heavy", default="conservative")
    ap.add_argument("--rules", nargs="+", default=["none", "static_heavy", "imu_accel:1.5"])
    ap.add_argument("--out", type=Path, default=Path("outputs/switcher"))
    ap.add_argument("--force", action="store_true")
    ap.add_argument(
        "--rate-limited",
        action="store_true",
        help="move parameters by at most one action step per scan (the env's action space)",
    )
    args = ap.parse_args(argv)
    lines = [
        "| track | rule | failed laps | median failure [m] | compute [model ms] | heavy share | "
        "scans | wall [s] |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for rule in args.rules:
        m = run_rule(
            args.track,
            rule,
            args.laps,
            args.seed,
            args.light,
            args.heavy,
            args.out,
            args.force,
            args.rate_limited,
        )
        med = m.get("median_failure_m")
        lines.append(
            f"| {args.track} | {m['rule']} | {m['failed_laps']}/{m['laps']} | "
            f"{'—' if med is None else f'{med:.0f}'} | {m['compute_cost_mean']:.1f} | "
            f"{m['heavy_share']:.2f} | {m['n_scans']} | {m['wall_s']:.0f} |"
        )
        print(lines[-1], flush=True)
    args.out.mkdir(parents=True, exist_ok=True)
    suffix = "-rl" if args.rate_limited else ""
    (args.out / f"table_{args.track}{suffix}.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
