"""Simulate laps on a race track and localize them with the adaptive front-end.

:class:`RaceScenario` owns the world, the sensor, the drive and the (cached) prior map of one
track; :func:`run_laps` localizes N laps with static parameters or with a controller that sets the
parameters before each scan, and records per-scan rows for the CSV, the plots and the metrics.
Ground truth is used only to measure the error, to detect a failed lap (error > 3 m, the paper's
threshold) and to re-initialise the localizer at the start of the next lap after a failure.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from adaptive_slam.config_build import POSITIVE, domains
from adaptive_slam.datasets.pointcloud import PointCloudScan
from adaptive_slam.errors import InputFormatError
from adaptive_slam.geometry import se3
from adaptive_slam.lidar.localizer import AdaptiveLocalizer, FrontEndConfig, ImuStream
from adaptive_slam.lidar.prior_map import PriorMap, accumulate, cache_dir, cache_key
from adaptive_slam.pipeline import StepResult
from adaptive_slam.sim.lidar3d import LidarModel, cast_scan
from adaptive_slam.sim.track import Track, TrackWorld, WorldConfig, resolve_track
from adaptive_slam.sim.vehicle import Drive, DriveConfig, simulate_drive

log = logging.getLogger(__name__)
FloatArray = NDArray[np.float64]


@domains(spacing_m=POSITIVE, voxel_m=POSITIVE, max_range_m=POSITIVE)
@dataclass
class SurveyConfig:
    """How the prior map is made: survey scans every ``spacing_m`` along the centre line with
    ground-truth poses (no motion distortion), accumulated at ``voxel_m``."""

    spacing_m: float = 4.0
    voxel_m: float = 0.4
    max_range_m: float = 150.0


@domains(fail_threshold_m=POSITIVE)
@dataclass
class ScenarioConfig:
    """Everything that defines the simulated laps of one track (not the front-end)."""

    track: str = "IMS"
    line: str = "raceline"
    sensor: str = "spinning64"
    motion_distortion: bool = True
    world: WorldConfig = field(default_factory=WorldConfig)
    # a test programme of target speeds in the paper's 45–120 mph (20–54 m/s) range, so the car
    # brakes and accelerates on straights too (on the IMS oval grip alone never forces braking)
    drive: DriveConfig = field(default_factory=lambda: DriveConfig(speed_changes_per_lap=6))
    survey: SurveyConfig = field(default_factory=SurveyConfig)
    fail_threshold_m: float = 3.0


def lidar_model(name: str) -> LidarModel:
    """Sensor preset by name: ``spinning64`` or ``luminar_iris``."""
    presets = {"spinning64": LidarModel.spinning64, "luminar_iris": LidarModel.luminar_iris}
    if name not in presets:
        from adaptive_slam.errors import ConfigError

        raise ConfigError(f"sensor={name!r}: use one of {', '.join(presets)}")
    return presets[name]()


class RaceScenario:
    """World + sensor + prior map of one track; builds the prior map once and caches it."""

    def __init__(self, config: ScenarioConfig, map_cache: Path | None = None) -> None:
        self.config = config
        self.track: Track = resolve_track(config.track)
        self.world = TrackWorld.build(self.track, config.world)
        self.model = lidar_model(config.sensor)
        self.map_cache = map_cache if map_cache is not None else cache_dir() / "maps"
        self._prior: PriorMap | None = None

    def path_xy(self) -> FloatArray:
        """The driven line: the racing line when asked for and available, else the centre."""
        if self.config.line == "raceline" and self.track.raceline is not None:
            return np.asarray(self.track.raceline, dtype=np.float64)
        return np.asarray(self.track.centre, dtype=np.float64)

    def prior_map(self) -> PriorMap:
        """The track's prior map, loaded from the cache or surveyed and cached."""
        if self._prior is not None:
            return self._prior
        sv = self.config.survey
        key = cache_key(
            {
                "track": self.track.name,
                "centre": self.track.centre.round(4).tolist()[
                    :: max(len(self.track.centre) // 50, 1)
                ],
                "world": asdict(self.config.world),
                "survey": asdict(sv),
                "sensor": self.config.sensor,
                "version": 1,
            }
        )
        path = self.map_cache / f"{self.track.name}-{key}.npz"
        if path.exists():
            try:
                self._prior = PriorMap.load(path)
            except InputFormatError as exc:  # a damaged cache heals: rebuilt and rewritten
                log.warning("%s; rebuilding the prior map", exc)
            else:
                log.info("prior map %s: %d points (cached)", path, len(self._prior))
                return self._prior
        start = time.perf_counter()
        pts = accumulate(self._survey_scans(), sv.voxel_m)
        self._prior = PriorMap(pts, sv.voxel_m)
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            self._prior.save(path, {"track": self.track.name, "key": key})
        except OSError as exc:  # a cache that cannot be written costs a rebuild next time
            log.warning("prior map cache %s not written: %s", path, exc.strerror or exc)
        log.info(
            "prior map %s: %d points surveyed in %.1f s",
            path,
            len(pts),
            time.perf_counter() - start,
        )
        return self._prior

    def _survey_scans(self) -> Iterator[FloatArray]:
        sv = self.config.survey
        model = replace(self.model, max_range_m=sv.max_range_m)
        rng = np.random.default_rng(12345)
        s_values = np.arange(0.0, self.track.length_m, sv.spacing_m)
        for s in s_values:
            pose = self.world.sensor_pose(float(s), self.config.drive.sensor_height_m)
            scan = cast_scan(self.world.scene, model, pose, rng, motion_distortion=False)
            yield se3.transform_points(pose, scan.points)

    def imu(self, drive: Drive, seed: int, rate_hz: float = 100.0) -> ImuStream:
        """The car's IMU over ``drive`` (``sim.imu``: ADIS16448-like noise and bias random
        walk, at ``rate_hz``), its own random stream from ``seed``: the ``imu`` motion prior's
        input and a ground-truth-free sensor a controller may read."""
        from adaptive_slam.sim.imu import simulate_imu

        data = simulate_imu(drive, rate_hz=rate_hz, rng=np.random.default_rng(seed + 4099))
        return ImuStream.from_data(data)

    def drive(self, laps: int, seed: int, standstill_s: float | None = None) -> Drive:
        """Ground-truth drive of ``laps`` laps (speed jitter and programme by seed);
        ``standstill_s`` overrides the configured standstill before the start."""
        changes: dict[str, Any] = {"laps": laps}
        if standstill_s is not None:
            changes["start_standstill_s"] = standstill_s
        cfg = replace(self.config.drive, **changes)
        return simulate_drive(
            self.path_xy(), cfg, np.random.default_rng(seed), height_fn=self.world.smooth_height
        )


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


def scans_of_drive(
    scenario: RaceScenario, drive: Drive, seed: int
) -> Iterator[tuple[int, PointCloudScan, FloatArray]]:
    """Ray-cast the scans of a drive: (sample index, scan, ground-truth sensor pose at the sweep
    start). The world is perturbed per lap (structure jitter, roughness) from the seed."""
    rng = np.random.default_rng(seed + 7919)
    world = scenario.world
    current_lap = -1
    for i, t in enumerate(drive.times):
        lap = int(drive.lap[i])
        if lap != current_lap:
            world = scenario.world.perturbed(seed * 1000 + lap) if lap > 0 else scenario.world
            current_lap = lap
        scan = cast_scan(
            world.scene,
            scenario.model,
            drive.pose_at if scenario.config.motion_distortion else drive.poses[i],
            rng,
            stamp=float(t),
            index=i,
            motion_distortion=scenario.config.motion_distortion,
        )
        yield i, scan, drive.poses[i]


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
) -> tuple[list[dict[str, Any]], list[LapRecord], Drive, FloatArray]:
    """Localize ``laps`` laps; returns per-scan rows, per-lap records, the drive and the
    estimated poses (NaN for scans not processed after a failure). ``max_scans`` stops after
    that many scans (a quick check of a track; the lap is then counted as it stands).

    ``controller(localizer, last_stats, i)`` may call ``set_params`` before each scan (``i`` the
    sample index of the scan about to be localized, so ``drive.times[i]`` is its time). After a
    failed lap the localizer is re-created at the next lap's ground-truth start pose (the
    parameters carry over); within a lap it is never corrected."""
    prior = scenario.prior_map()
    drive = scenario.drive(laps, seed)
    imu = scenario.imu(drive, seed) if frontend.motion_prior == "imu" else None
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
        rows.append(row)
        if on_row is not None:
            on_row(row)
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


def scan_motion(drive: Drive, i: int) -> FloatArray:
    """Ground-truth motion over one scan period from sample ``i`` (4×4, in its sensor frame)."""
    dt = float(drive.times[1] - drive.times[0])
    return se3.between(drive.poses[i], drive.pose_at(np.array([drive.times[i] + dt]))[0])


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
