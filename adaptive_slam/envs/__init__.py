"""TorchRL environments that turn a pipeline into an MDP: the racing paper's parameter adaptation
(:class:`ParamAdaptEnv`), its reward (:func:`racing_reward`) and the scan sources episodes are
drawn from."""

from adaptive_slam.envs.param_adapt import INFO_KEYS, ParamAdaptEnv, pose_increment
from adaptive_slam.envs.reward import (
    TERM_KEYS,
    RewardConfig,
    calibrate_cost_to_ms,
    icp_time_ms,
    racing_reward,
)
from adaptive_slam.envs.sources import ScanLogSource, ScanSource, SimulatedHallwaySource

__all__ = [
    "INFO_KEYS",
    "TERM_KEYS",
    "ParamAdaptEnv",
    "RewardConfig",
    "ScanLogSource",
    "ScanSource",
    "SimulatedHallwaySource",
    "calibrate_cost_to_ms",
    "icp_time_ms",
    "pose_increment",
    "racing_reward",
]
