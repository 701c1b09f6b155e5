"""Factories of the 2D environments, for Hydra's ``_target_`` (``conf/env/slam2d_*.yaml``).

Plain, typed arguments in, a ready environment out, so that the environment classes never see a
config (kiss-icp's ``get_*(config)`` style at the edge). Both run the 2D ICP SLAM
(:class:`~adaptive_slam.slam2d.slam.Slam2D`) on the simulated laboratory-and-hallway loop
(:class:`~adaptive_slam.envs.sources.SimulatedHallwaySource`); ``slam`` overrides fields of
:class:`~adaptive_slam.slam2d.config.Slam2DConfig` (nested mappings, checked key by key).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from adaptive_slam.config_build import POSITIVE, at_least, build_dataclass, domains
from adaptive_slam.envs.keyframe_gate import KeyframeGateEnv, KeyframeRewardConfig
from adaptive_slam.envs.param_adapt import Context, ParamAdaptEnv, PoseObs
from adaptive_slam.envs.reward import RewardConfig, check_gap_source
from adaptive_slam.envs.sources import SimulatedHallwaySource
from adaptive_slam.envs.traits import ActionKind, env_traits
from adaptive_slam.errors import ConfigError
from adaptive_slam.slam2d.config import Slam2DConfig
from adaptive_slam.slam2d.slam import Slam2D

__all__ = ["make_slam2d_keyframe_env", "make_slam2d_param_env"]


def _slam_config(slam: Mapping[str, Any] | None) -> Slam2DConfig:
    return build_dataclass(Slam2DConfig, dict(slam or {}), prefix="env.slam")


def _source(
    seed: int, max_scans: int | None, max_steps: int | None, world_seed: int
) -> SimulatedHallwaySource:
    # An episode reads at most max_steps + 1 scans (the reset's scan, then one per step), so a
    # short run (debug=smoke) does not simulate the whole ~312-scan loop at every reset.
    if max_scans is None and max_steps is not None:
        max_scans = max_steps + 1
    return SimulatedHallwaySource(seed=seed, max_scans=max_scans, world_seed=world_seed)


def check_slam2d_param_env(node: Mapping[str, Any]) -> None:
    """The cheap check of an ``env=slam2d_params`` node (``train`` runs it before any work): the
    2D SLAM has no wheel-speed sensor, so no ``reward.w_gap`` penalty."""
    reward = node.get("reward")
    if isinstance(reward, Mapping):
        check_gap_source(reward.get("w_gap", 0.0), False, _NO_GAP_2D)


#: What a wheel-speed-gap penalty needs, said to a 2D-SLAM env's user.
_NO_GAP_2D = "env=race with env.along_track=true (the 2D SLAM has no wheel-speed sensor)"


@env_traits("observation", action=ActionKind.continuous, check=check_slam2d_param_env)
@domains(max_scans=at_least(2), max_steps=at_least(1))
def make_slam2d_param_env(
    seed: int = 0,
    max_scans: int | None = None,
    reward: RewardConfig | None = None,
    context: Context | str = Context.constrainability,
    *,
    max_steps: int | None = None,
    world_seed: int = 0,
    pose_obs: PoseObs | str = PoseObs.increment,
    param_names: Sequence[str] | None = None,
    carry_params: bool = True,
    include_params_in_obs: bool = True,
    info_keys: bool = False,
    slam: Mapping[str, Any] | None = None,
    device: str = "cpu",
) -> ParamAdaptEnv:
    """The racing paper's parameter-adaptation MDP (:class:`ParamAdaptEnv`) on the 2D SLAM.

    Episode ``e`` simulates the hallway loop with noise seed ``seed + e`` (``max_scans`` scans, by
    default the whole loop, or ``max_steps + 1`` when only ``max_steps`` is given); ``reward`` is
    the racing reward's constants (calibrated for 2D: ``conf/reward/slam2d.yaml``); ``context``
    the state's score (``"constrainability"`` or the raw ``"eigenvalues"`` of the baseline). The
    remaining arguments are :class:`ParamAdaptEnv`'s."""
    if reward is not None and not isinstance(reward, RewardConfig):
        raise ConfigError(
            f"env.reward: the parameter-adaptation env takes a RewardConfig (reward=slam2d or "
            f"reward=racing), got {type(reward).__name__}"
        )
    if reward is not None:
        check_gap_source(reward.w_gap, False, _NO_GAP_2D)
    slam_config = _slam_config(slam)
    return ParamAdaptEnv(
        lambda _scans: Slam2D(slam_config),
        _source(seed, max_scans, max_steps, world_seed),
        reward,
        context=context,
        pose_obs=pose_obs,
        param_names=None if param_names is None else list(param_names),
        carry_params=carry_params,
        max_steps=max_steps,
        include_params_in_obs=include_params_in_obs,
        info_keys=info_keys,
        seed=seed,
        device=device,
    )


@env_traits("imu", "imu_mask", "context", action=ActionKind.binary)
@domains(
    max_scans=at_least(2),
    max_steps=at_least(1),
    t_max=at_least(1),
    max_keyframe_gap_m=POSITIVE,
    max_keyframe_gap_rad=POSITIVE,
)
def make_slam2d_keyframe_env(
    seed: int = 0,
    max_scans: int | None = None,
    reward: KeyframeRewardConfig | None = None,
    *,
    max_steps: int | None = None,
    world_seed: int = 0,
    t_max: int = 16,
    max_keyframe_gap_m: float | None = None,
    max_keyframe_gap_rad: float | None = None,
    two_stage: bool = False,
    slam: Mapping[str, Any] | None = None,
    device: str = "cpu",
) -> KeyframeGateEnv:
    """The multitask paper's keyframe / loop-trigger gate (:class:`KeyframeGateEnv`) on the 2D
    SLAM over the simulated hallway loop; episodes and scans as in :func:`make_slam2d_param_env`,
    ``reward`` the paper's α / β weights (``conf/reward/keyframe.yaml``), the remaining arguments
    are :class:`KeyframeGateEnv`'s. The env is seeded with ``seed``."""
    if reward is not None and not isinstance(reward, KeyframeRewardConfig):
        raise ConfigError(
            f"env.reward: the keyframe-gate env takes a KeyframeRewardConfig (reward=keyframe), "
            f"got {type(reward).__name__}"
        )
    env = KeyframeGateEnv(
        _source(seed, max_scans, max_steps, world_seed),
        slam_config=_slam_config(slam),
        reward=reward,
        t_max=t_max,
        max_steps=max_steps,
        max_keyframe_gap_m=max_keyframe_gap_m,
        max_keyframe_gap_rad=max_keyframe_gap_rad,
        two_stage=two_stage,
        device=device,
    )
    env.set_seed(seed)
    return env
