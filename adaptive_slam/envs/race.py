"""The racing paper's MDP on the simulated race track: :class:`RaceLapSource` yields the scans of
one lap per episode, :func:`make_race_env` wraps the adaptive front-end in a
:class:`ParamAdaptEnv`.

Every episode is one lap with its own speed programme and sensor noise (seed + episode); the
localizer starts each lap at the lap's ground-truth start pose and velocity (initialisation only).
A lap whose ground-truth position error exceeds the paper's 3 m is truncated — an evaluation rule
that never reaches the observation or the reward. The first lap can begin with the car standing
still (``standstill_s``, the paper's 5 s warm start of the online learner).

With ``along_track`` (off by default; not the paper's state) the state also holds the
front-end's along-track checks (``lidar.along_track``): ``imu_dv_gap``, its estimated speed
change over the last two windows of 5 scans against the accelerometer's, and ``wheel_v_gap``,
its mean speed over the last window against the lap's simulated wheel-speed sensor
(``sim.wheel_speed``) — both ground-truth-free, 0 until 11 / 6 scans of the lap were localized.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from adaptive_slam.config_build import NON_NEGATIVE, at_least, build_dataclass, domains
from adaptive_slam.envs.param_adapt import Context, ParamAdaptEnv, PoseObs
from adaptive_slam.envs.reward import RewardConfig, check_gap_source
from adaptive_slam.envs.traits import ActionKind, env_traits
from adaptive_slam.errors import ConfigError
from adaptive_slam.lidar.along_track import AlongTrackCheck
from adaptive_slam.lidar.localize_config import check_frontend
from adaptive_slam.lidar.localizer import AdaptiveLocalizer, FrontEndConfig, ImuStream
from adaptive_slam.lidar.race_scenario import (
    RaceScenario,
    ScenarioConfig,
    scan_motion,
    scans_of_drive,
)
from adaptive_slam.pipeline import StepResult
from adaptive_slam.sim.vehicle import Drive
from adaptive_slam.sim.wheel_speed import WheelSpeedData, simulate_wheel_speed

FloatArray = NDArray[np.float64]


def load_frontend(name: str) -> FrontEndConfig:
    """A named static front-end configuration, ``conf/env/frontend/<name>.yaml``, for callers
    without Hydra (benchmarks); ``train`` and ``localize`` compose the same file as a node."""
    import importlib.resources

    from omegaconf import OmegaConf

    root = importlib.resources.files("adaptive_slam.conf") / "env" / "frontend"
    path = root / f"{name}.yaml"
    if not path.is_file():
        names = sorted(p.name[:-5] for p in root.iterdir() if p.name.endswith(".yaml"))
        raise ConfigError(f"frontend={name!r}: no such configuration; use one of {names}")
    values = OmegaConf.to_container(OmegaConf.create(path.read_text()))
    assert isinstance(values, dict)
    return frontend_config({str(k): v for k, v in values.items()}, "frontend")


def frontend_config(
    values: FrontEndConfig | Mapping[str, Any] | None, prefix: str
) -> FrontEndConfig:
    """``values`` (a composed ``env.frontend`` node) as a checked :class:`FrontEndConfig`:
    :class:`ConfigError` naming ``<prefix>.<key>`` otherwise (:func:`check_frontend`)."""
    if isinstance(values, FrontEndConfig):
        fe = values
    else:
        items = {str(k): v for k, v in (values or {}).items()}
        try:
            fe = build_dataclass(FrontEndConfig, items, prefix)
        except ConfigError as exc:  # FrontEndConfig's own checks do not know the key's path
            if str(exc).startswith(prefix):
                raise
            raise ConfigError(f"{prefix}: {exc}") from None
    check_frontend(fe, prefix)
    return fe


def check_race_env(node: Mapping[str, Any]) -> None:
    """Every check of an ``env=race`` node that needs neither the prior map nor a scan: the
    front-end, the scenario and a wheel-speed-gap penalty without ``along_track`` (``train``
    runs it before any work)."""
    reward = node.get("reward")
    if isinstance(reward, Mapping):
        check_gap_source(reward.get("w_gap", 0.0), bool(node.get("along_track", False)))
    frontend_config(node.get("frontend"), "env.frontend")
    values: dict[str, Any] = {"track": node.get("track", "IMS"), **(node.get("scenario") or {})}
    build_dataclass(ScenarioConfig, values, "env.scenario")


class RaceLapSource:
    """One simulated lap per episode: ray-cast scans with ground truth in the info dicts
    (``gt_pose`` 4×4, ``timestamp``, ``distance_m`` along the lap, ``speed_mps``)."""

    def __init__(self, scenario: RaceScenario, seed: int = 0, standstill_s: float = 0.0) -> None:
        self.scenario = scenario
        self.base_seed = seed
        self.standstill_s = standstill_s
        self._episode = -1
        self._drive: Drive | None = None
        self._iter: Any = None
        self._lap_seed = seed
        self._imu: ImuStream | None = None
        self._wheel: WheelSpeedData | None = None

    def reset(self, seed: int | None = None) -> None:
        """Start a lap: ``seed`` picks it (default the next one of the source's own sequence)."""
        self._episode = self._episode + 1 if seed is None else seed - self.base_seed
        lap_seed = self.base_seed + self._episode
        self._lap_seed = lap_seed
        standstill = self.standstill_s if self._episode == 0 else 0.0
        self._drive = self.scenario.drive(1, lap_seed, standstill_s=standstill)
        self._iter = scans_of_drive(self.scenario, self._drive, lap_seed)
        self._imu = None
        self._wheel = None

    def next(self) -> tuple[Any, dict[str, Any]] | None:
        """The next scan of the lap and its ground-truth info, or ``None`` at the lap's end."""
        assert self._iter is not None and self._drive is not None, "call reset() first"
        item = next(self._iter, None)
        if item is None:
            return None
        i, scan, gt = item
        d = self._drive
        info = {
            "gt_pose": gt,
            "timestamp": float(d.times[i]),
            "distance_m": float(d.s[i] - d.s[0]),
            "speed_mps": float(d.speed[i]),
        }
        return scan, info

    def initial_pose(self) -> FloatArray | None:
        """Ground-truth sensor pose at the lap start."""
        return None if self._drive is None else self._drive.poses[0]

    def imu(self) -> ImuStream:
        """The lap's IMU stream (for the ``imu`` motion prior and the IMU-window observation),
        simulated once per lap from the lap's seed."""
        assert self._drive is not None
        if self._imu is None:
            self._imu = self.scenario.imu(self._drive, self._lap_seed)
        return self._imu

    def wheel(self) -> WheelSpeedData:
        """The lap's wheel-speed sensor (``sim.wheel_speed``: scale error, slip, noise),
        simulated once per lap from the lap's seed (the ``along_track`` state)."""
        assert self._drive is not None
        if self._wheel is None:
            rng = np.random.default_rng(self._lap_seed + 6007)
            self._wheel = simulate_wheel_speed(self._drive, rng=rng)
        return self._wheel

    def imu_samples(self, t0: float | None, t1: float) -> FloatArray:
        """The lap's IMU samples with time in (t0, t1] (``t0`` ``None``: none), (K, 6)
        [acc, gyro] in the sensor frame: measurements, noise and bias included."""
        imu = self.imu()
        if t0 is None:
            return np.zeros((0, 6))
        lo = int(np.searchsorted(imu.times, t0, side="right"))
        hi = int(np.searchsorted(imu.times, t1, side="right"))
        return np.concatenate([imu.acc[lo:hi], imu.gyro[lo:hi]], axis=1)

    def initial_velocity(self) -> FloatArray:
        """Ground-truth motion over one scan period at the lap start (4×4, sensor frame)."""
        assert self._drive is not None
        return scan_motion(self._drive, 0)


#: the stats the ``along_track`` option adds to the state, in order
ALONG_TRACK_KEYS = ("imu_dv_gap", "wheel_v_gap")


class AlongTrackLocalizer(AdaptiveLocalizer):
    """The front-end with its along-track checks in the stats (:data:`ALONG_TRACK_KEYS`): each
    step feeds the estimate to an :class:`AlongTrackCheck` over the lap's IMU and wheel-speed
    sensor (one localizer per lap, so the history starts with the lap)."""

    def __init__(self, *args: Any, check: AlongTrackCheck, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.along_track = check

    def step(self, scan: Any) -> StepResult:
        result = super().step(scan)
        self.along_track.update(float(scan.stamp), result.pose)
        result.stats["imu_dv_gap"] = self.along_track.imu_gap()
        result.stats["wheel_v_gap"] = self.along_track.wheel_gap()
        return result


@env_traits(
    "observation", "imu", "imu_mask", "context", action=ActionKind.continuous, check=check_race_env
)
@domains(laps=at_least(1), max_steps=at_least(1), standstill_s=NON_NEGATIVE, imu_window=at_least(1))
def make_race_env(
    track: str = "IMS",
    frontend: FrontEndConfig | Mapping[str, Any] | None = None,
    reward: RewardConfig | None = None,
    context: Context | str = Context.constrainability,
    seed: int = 0,
    laps: int = 1,
    scenario: dict[str, Any] | None = None,
    max_steps: int | None = None,
    map_cache: str | None = None,
    pose_obs: PoseObs | str = PoseObs.increment,
    standstill_s: float = 0.0,
    param_names: list[str] | None = None,
    imu_window: int = 16,
    along_track: bool = False,
) -> ParamAdaptEnv:
    """The race-track parameter-adaptation environment.

    ``frontend`` is the starting front-end configuration (a :class:`FrontEndConfig` or the
    composed ``env.frontend`` node, a file of ``conf/env/frontend/``; ``None``: the defaults),
    its ``engine`` one of ``lidar.registration.ENGINES`` and its ``motion_prior``
    ``constant_velocity`` or ``imu``; ``scenario`` overrides
    :class:`ScenarioConfig` keys (e.g. ``{"world": {"ground_roughness_m": 0.03}}``); ``laps`` is
    informational for the trainer (one episode = one lap); ``standstill_s`` the warm-start
    standstill before the first lap; ``imu_window`` the IMU samples per observation (the
    ``imu`` / ``imu_mask`` / ``context`` tokens of the shared encoder; 10 per scan at 100 Hz IMU
    and 10 Hz scans, the rest padding); ``along_track`` adds the along-track checks to the
    state (module docstring); ``max_steps`` truncates episodes after that many scans;
    ``map_cache`` is the prior-map cache folder (``None``: ``$ADAPTIVE_SLAM_CACHE`` or
    ``~/.cache``); ``pose_obs`` the pose part of the state (``increment``, ``velocity`` or
    ``none``); ``param_names`` the controlled parameters (``None``: all of the front-end's
    ``param_space``)."""
    del laps  # one episode per lap; the trainer decides how many steps to run
    if reward is not None:
        check_gap_source(reward.w_gap, along_track, "along_track=True")
    fe = frontend_config(frontend, "env.frontend")  # checked before the (slow) map survey
    values: dict[str, Any] = {"track": track, **(scenario or {})}
    scen_cfg = build_dataclass(ScenarioConfig, values, "env.scenario")
    scen = RaceScenario(scen_cfg, map_cache=Path(map_cache) if map_cache else None)
    prior = scen.prior_map()
    source = RaceLapSource(scen, seed=seed, standstill_s=standstill_s)

    def factory(src: Any) -> AdaptiveLocalizer:
        pose = src.initial_pose()
        imu = src.imu() if fe.motion_prior == "imu" else None
        v0 = src.initial_velocity()
        if not along_track:
            return AdaptiveLocalizer(prior, pose, fe, initial_velocity=v0, imu=imu)
        sensors, wheel = src.imu(), src.wheel()
        check = AlongTrackCheck(5, sensors.times, sensors.acc[:, 0], wheel.times, wheel.speed)
        return AlongTrackLocalizer(prior, pose, fe, initial_velocity=v0, imu=imu, check=check)

    return ParamAdaptEnv(
        factory,
        source,
        reward or RewardConfig(),
        context=context,
        pose_obs=pose_obs,
        param_names=param_names,
        max_steps=max_steps,
        seed=seed,
        fail_threshold_m=scen_cfg.fail_threshold_m,
        imu_window=imu_window,
        extra_context=ALONG_TRACK_KEYS if along_track else (),
    )
