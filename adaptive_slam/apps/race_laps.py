"""Simulate laps on a race track and localize them with the adaptive front-end.

:func:`run_laps` localizes N laps of a :class:`~adaptive_slam.lidar.race_scenario.RaceScenario`
with static parameters or with a controller that sets the parameters before each scan, and
records per-scan rows for the CSV, the plots and the metrics. Ground truth is used only to
measure the error, to detect a failed lap (error > 3 m, the paper's threshold) and to
re-initialise the localizer at the start of the next lap after a failure.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from adaptive_slam.geometry import se3
from adaptive_slam.lidar.along_track import AlongTrackCheck
from adaptive_slam.lidar.localizer import AdaptiveLocalizer, FrontEndConfig, ImuStream
from adaptive_slam.lidar.prior_map import PriorMap
from adaptive_slam.lidar.race_scenario import RaceScenario, scan_motion, scans_of_drive
from adaptive_slam.pipeline import StepResult
from adaptive_slam.sim.vehicle import Drive
from adaptive_slam.sim.wheel_speed import simulate_wheel_speed

#: windows (scans) of the along-track checks written to the rows (evaluation columns
#: ``imu_dv_gap_w<n>`` and ``wheel_v_gap_w<n>``, ``lidar.along_track``)
ALONG_TRACK_WINDOWS = (5, 10)

FloatArray = NDArray[np.float64]


Controller = Callable[[AdaptiveLocalizer, dict[str, Any] | None, int], None]


@dataclass
class LapRecord:
    """Per-lap summary: whether and where (distance along the lap, metres) it failed."""

    lap: int
    n_scans: int
    failed: bool
    first_failure_m: float | None
    max_error_m: float
    mean_error_m: float


@dataclass(frozen=True)
class ScanEvent:
    """One localized scan, handed to ``run_laps``' ``on_scan`` observers after its step: the
    sample ``index`` and its ``time_s``, the ``lap``, the ``localizer`` (its state after the
    step; observers only read it), the step's ``result``, the ``params`` the scan was localized
    with, the ground-truth sensor pose ``true_pose`` (4×4; evaluation only) and the CSV ``row``."""

    index: int
    time_s: float
    lap: int
    localizer: AdaptiveLocalizer
    result: StepResult
    params: dict[str, float]
    true_pose: FloatArray
    row: dict[str, Any]


def run_laps(
    scenario: RaceScenario,
    frontend: FrontEndConfig,
    laps: int,
    seed: int,
    controller: Controller | None = None,
    stop_lap_on_failure: bool = True,
    on_row: Callable[[dict[str, Any]], None] | None = None,
    progress: bool = False,
    max_scans: int | None = None,
    on_scan: Callable[[ScanEvent], None] | None = None,
) -> tuple[list[dict[str, Any]], list[LapRecord], Drive, FloatArray]:
    """Localize ``laps`` laps; returns per-scan rows, per-lap records, the drive and the
    estimated poses (NaN for scans not processed after a failure). ``max_scans`` stops after
    that many scans (a quick check of a track; the lap is then counted as it stands).

    ``controller(localizer, last_stats, i)`` may call ``set_params`` before each scan (``i`` the
    sample index of the scan about to be localized, so ``drive.times[i]`` is its time). After a
    failed lap the localizer is re-created at the next lap's ground-truth start pose (the
    parameters carry over); within a lap it is never corrected. ``on_row(row)`` and
    ``on_scan(event)`` (a :class:`ScanEvent`, e.g. a live view) observe each localized scan."""
    prior = scenario.prior_map()
    drive = scenario.drive(laps, seed)
    imu = scenario.imu(drive, seed) if frontend.motion_prior == "imu" else None
    # ground-truth-free along-track checks of the estimate against the car's IMU and a
    # wheel-speed sensor (evaluation columns; a controller reads its own sensors)
    check_imu = imu if imu is not None else scenario.imu(drive, seed)
    wheel = simulate_wheel_speed(drive, rng=np.random.default_rng(seed + 6007))
    checks = [
        AlongTrackCheck(n, check_imu.times, check_imu.acc[:, 0], wheel.times, wheel.speed)
        for n in ALONG_TRACK_WINDOWS
    ]
    est = np.full((len(drive.times), 4, 4), np.nan)
    rows: list[dict[str, Any]] = []
    records: list[LapRecord] = []
    loc: AdaptiveLocalizer | None = None
    lap_state: dict[str, Any] = {}
    last_stats: dict[str, Any] | None = None
    fail = scenario.config.fail_threshold_m
    iterator = scans_of_drive(scenario, drive, seed)
    if progress:
        from rich.progress import track as rich_track

        iterator = iter(rich_track(iterator, total=len(drive.times), description="localizing"))

    def close_lap() -> None:
        if lap_state:
            errs = np.asarray(lap_state["errors"])
            records.append(
                LapRecord(
                    lap_state["lap"],
                    len(errs),
                    lap_state["failure"] is not None,
                    lap_state["failure"],
                    float(errs.max()) if len(errs) else float("nan"),
                    float(errs.mean()) if len(errs) else float("nan"),
                )
            )

    for i, scan, gt in iterator:
        if max_scans is not None and i >= max_scans:
            break
        lap = int(drive.lap[i])
        if not lap_state or lap != lap_state["lap"]:
            close_lap()
            failed_before = bool(records and records[-1].failed)
            if loc is None or failed_before:
                params = None if loc is None else loc.params
                loc = _initial_localizer(prior, drive, i, frontend, params, imu)
                for check in checks:
                    check.reset()
            lap_state = {"lap": lap, "errors": [], "failure": None, "s0": float(drive.s[i])}
        assert loc is not None
        if lap_state["failure"] is not None and stop_lap_on_failure:
            continue
        if controller is not None:
            controller(loc, last_stats, i)
        params = loc.params
        result: StepResult = loc.step(scan)
        est[i] = result.pose
        err = se3.translation_error(result.pose, gt)
        lap_state["errors"].append(err)
        along = float(drive.s[i] - lap_state["s0"])
        if err > fail and lap_state["failure"] is None:
            lap_state["failure"] = along
        last_stats = result.stats
        row = _row(i, drive, lap, along, err, result, params)
        # evaluation only (never seen by a controller): the section kind, the error in the
        # true sensor frame (x along the car's heading) and the programme's acceleration
        row["section"] = scenario.world.section_at(float(drive.s[i]))
        e_sensor = gt[:3, :3].T @ (result.pose[:3, 3] - gt[:3, 3])
        row["error_along_m"], row["error_lateral_m"], row["error_vertical_m"] = (
            float(e_sensor[0]),
            float(e_sensor[1]),
            float(e_sensor[2]),
        )
        row["accel_mps2"] = _acceleration(drive, i)
        for check in checks:
            check.update(float(drive.times[i]), result.pose)
            row[f"imu_dv_gap_w{check.window_scans}"] = check.imu_gap()
            row[f"wheel_v_gap_w{check.window_scans}"] = check.wheel_gap()
        rows.append(row)
        if on_row is not None:
            on_row(row)
        if on_scan is not None:
            on_scan(ScanEvent(i, float(drive.times[i]), lap, loc, result, params, gt, row))
    close_lap()
    return rows, records, drive, est


def _acceleration(drive: Drive, i: int) -> float:
    """The speed programme's longitudinal acceleration at sample ``i`` (m/s², central
    difference of the sampled speed)."""
    lo, hi = max(i - 1, 0), min(i + 1, len(drive.times) - 1)
    if hi == lo:
        return 0.0
    return float((drive.speed[hi] - drive.speed[lo]) / (drive.times[hi] - drive.times[lo]))


def _initial_localizer(
    prior: PriorMap,
    drive: Drive,
    i: int,
    frontend: FrontEndConfig,
    params: dict[str, float] | None,
    imu: ImuStream | None = None,
) -> AdaptiveLocalizer:
    """A localizer at the ground-truth pose of sample ``i`` with the ground-truth motion over
    the next scan period as its constant-velocity prior (initialisation only); ``imu`` is the
    drive's IMU stream for the ``imu`` motion prior."""
    cfg = frontend if params is None else replace(frontend, params=params)
    dt = float(drive.times[1] - drive.times[0])
    return AdaptiveLocalizer(
        prior,
        drive.poses[i],
        cfg,
        initial_velocity=scan_motion(drive, i),
        imu=imu,
        scan_period_s=dt,
    )


def _row(
    i: int,
    drive: Drive,
    lap: int,
    along: float,
    err: float,
    result: StepResult,
    params: dict[str, float],
) -> dict[str, Any]:
    st = result.stats
    row: dict[str, Any] = {
        "index": i,
        "time_s": float(drive.times[i]),
        "lap": lap,
        "distance_m": along,
        "speed_mps": float(drive.speed[i]),
        "position_error_m": err,
        "x": float(result.pose[0, 3]),
        "y": float(result.pose[1, 3]),
        "z": float(result.pose[2, 3]),
        "skipped": result.skipped,
    }
    for key, value in st.items():
        if isinstance(value, np.ndarray):
            for k, v in enumerate(value):
                row[f"{key}_{k}"] = float(v)
        else:
            row[key] = value
    for key, value in params.items():
        row[f"param_{key}"] = value
    return row
