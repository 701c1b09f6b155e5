"""The simulated race scenario of one track: the world, the sensor, the drive, the car's IMU and
the (cached) prior map, and the ray-cast scans of a drive.

:class:`RaceScenario` is what the scenario loop (:mod:`adaptive_slam.apps.race_laps`) and the
racing environment (:mod:`adaptive_slam.envs.race`) localize against.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Iterator
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from adaptive_slam.config_build import POSITIVE, domains
from adaptive_slam.datasets.pointcloud import PointCloudScan
from adaptive_slam.errors import InputFormatError
from adaptive_slam.geometry import se3
from adaptive_slam.lidar.localizer import ImuStream
from adaptive_slam.lidar.prior_map import PriorMap, accumulate, cache_dir, cache_key
from adaptive_slam.sim.lidar3d import LidarModel, cast_scan
from adaptive_slam.sim.track import Track, resolve_track
from adaptive_slam.sim.track_world import TrackWorld
from adaptive_slam.sim.vehicle import Drive, DriveConfig, simulate_drive
from adaptive_slam.sim.world_config import WorldConfig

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


def scan_motion(drive: Drive, i: int) -> FloatArray:
    """Ground-truth motion over one scan period from sample ``i`` (4×4, in its sensor frame)."""
    dt = float(drive.times[1] - drive.times[0])
    return se3.between(drive.poses[i], drive.pose_at(np.array([drive.times[i] + dt]))[0])
