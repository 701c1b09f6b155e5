"""The along-track check columns (``imu_dv_gap_w<n>``, ``wheel_v_gap_w<n>``) for a ``localize``
run written before they existed: recomputed from its ``trajectory.kitti`` and ``scans.csv`` with
the same IMU and wheel-speed streams, windows and resets as ``apps.race_laps.run_laps``.

    python benchmarks/along_track_columns.py outputs/diag/IMS_initial_tuned \
        --track IMS --laps 10 --seed 0

writes ``RUN/scans_along.csv`` (``scans.csv`` plus the columns; existing ones are replaced), for
``benchmarks/score_auc.py RUN/scans_along.csv``. The run's drive must be the one of
``--track/--laps/--seed`` (a drive's random draws depend on its number of laps). On a run that
has the columns already it checks them (``--check``: the largest difference is printed).
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

import numpy as np


def columns(
    run: Path, track: str, laps: int, seed: int, windows: list[str] | None = None
) -> tuple[list[dict[str, str]], dict]:
    """The rows of ``RUN/scans.csv`` and the recomputed columns; ``windows`` as ``N`` or
    ``N:LAG`` (scans; default ``run_laps``' windows, adjacent)."""
    from adaptive_slam.apps.race_laps import ALONG_TRACK_WINDOWS
    from adaptive_slam.lidar.along_track import AlongTrackCheck
    from adaptive_slam.lidar.race_scenario import RaceScenario, ScenarioConfig
    from adaptive_slam.sim.wheel_speed import simulate_wheel_speed

    with open(run / "scans.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    poses = np.loadtxt(run / "trajectory.kitti").reshape(-1, 3, 4)
    if len(poses) != len(rows):
        raise SystemExit(f"{run}: {len(poses)} poses for {len(rows)} rows")
    scenario = RaceScenario(ScenarioConfig(track=track))
    drive = scenario.drive(laps, seed)
    imu = scenario.imu(drive, seed)
    wheel = simulate_wheel_speed(drive, rng=np.random.default_rng(seed + 6007))
    pairs = [(n, 0) for n in ALONG_TRACK_WINDOWS]
    if windows:
        pairs = [(int(w.partition(":")[0]), int(w.partition(":")[2] or 0)) for w in windows]
    checks = [
        AlongTrackCheck(n, imu.times, imu.acc[:, 0], wheel.times, wheel.speed, lag_scans=lag)
        for n, lag in pairs
    ]
    out: dict[str, list[float]] = {}
    lap, failed = None, False
    for row, p in zip(rows, poses, strict=True):
        if row["lap"] != lap:
            if lap is None or failed:  # run_laps re-creates the localizer: the checks reset
                for c in checks:
                    c.reset()
            lap, failed = row["lap"], False
        pose = np.eye(4)
        pose[:3, :] = p
        for c in checks:
            c.update(float(drive.times[int(row["index"])]), pose)
            lag = f"_l{c.lag_scans}" if c.lag_scans > c.window_scans else ""
            out.setdefault(f"imu_dv_gap_w{c.window_scans}{lag}", []).append(c.imu_gap())
            if not lag:
                out.setdefault(f"wheel_v_gap_w{c.window_scans}", []).append(c.wheel_gap())
        failed = failed or float(row["position_error_m"]) > scenario.config.fail_threshold_m
    return rows, out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("run", type=Path)
    ap.add_argument("--track", required=True)
    ap.add_argument("--laps", type=int, required=True)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--check", action="store_true", help="compare with the run's own columns")
    ap.add_argument("--windows", nargs="*", default=None, help="N or N:LAG scans (e.g. 5 5:30)")
    args = ap.parse_args(argv)
    rows, cols = columns(args.run, args.track, args.laps, args.seed, args.windows)
    if args.check:
        worst = 0.0
        for key, values in cols.items():
            own = np.array([float(r[key]) for r in rows])
            new = np.array(values)
            same_nan = np.isnan(own) == np.isnan(new)
            if not same_nan.all():
                raise SystemExit(f"{key}: NaN where the run has a value ({(~same_nan).sum()} rows)")
            ok = np.isfinite(own)
            worst = max(worst, float(np.max(np.abs(own[ok] - new[ok]), initial=0.0)))
        print(f"largest difference from the run's own columns: {worst:.3g} m/s")
        return 0
    for key, values in cols.items():
        for r, v in zip(rows, values, strict=True):
            r[key] = repr(float(v))
    path = args.run / "scans_along.csv"
    with open(path, "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
