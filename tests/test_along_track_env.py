"""The along-track checks in the env's state (``extra_context``, the race env's
``along_track``): exact values on a fake pipeline, the schema's refusal naming the key, and
(slow) the race env's two entries."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_module
from hydra.errors import ConfigCompositionException

from adaptive_slam.envs import ParamAdaptEnv, RewardConfig
from adaptive_slam.errors import ConfigError
from adaptive_slam.geometry import se3
from adaptive_slam.pipeline import ParamSpec, StepResult, clamp_params


class _Fake:
    """Moves 1 m a scan; reports ``gap`` = the scan index (NaN on the first scan)."""

    score_dim = 2
    pose_dim = 6
    param_space = (ParamSpec("voxel_m", 0.1, 2.0, 0.1),)

    def __init__(self) -> None:
        self.pose = np.eye(4)
        self._params = {"voxel_m": 1.0}
        self.k = 0

    @property
    def params(self) -> dict[str, float]:
        return dict(self._params)

    def set_params(self, **values: float) -> dict[str, float]:
        applied, _ = clamp_params(self.param_space, values)
        self._params.update(applied)
        return applied

    def step(self, scan: Any) -> StepResult:
        stats = {
            "icp_time_ms": 5.0,
            "compute_cost": 5.0,
            "residual": 0.1,
            "n_down": 1000,
            "n_match": 800,
            "iterations": 5,
            "constrainability": np.array([0.25, 0.75]),
            "hessian_eigenvalues": np.ones(2),
            "healthy": True,
            "gap": math.nan if self.k == 0 else float(self.k),
        }
        self.k += 1
        self.pose = self.pose @ se3.from_xyz_ypr([1.0, 0.0, 0.0], 0.0)
        return StepResult(self.pose.copy(), stats)


class _Source:
    def __init__(self, n: int = 5) -> None:
        self.n, self.k = n, 0

    def reset(self, seed: int | None = None) -> None:
        self.k = 0

    def next(self) -> tuple[Any, dict[str, Any]] | None:
        if self.k >= self.n:
            return None
        self.k += 1
        gt = se3.from_xyz_ypr([float(self.k), 0.0, 0.0], 0.0)
        return "scan", {"gt_pose": gt, "timestamp": 0.1 * self.k}


def test_extra_context_follows_the_score_in_the_observation() -> None:
    env = ParamAdaptEnv(lambda s: _Fake(), _Source(), RewardConfig(), extra_context=["gap"])
    assert env.obs_dim == 6 + 2 + 1 + 1
    td = env.reset()
    np.testing.assert_allclose(td["observation"][6:9], [0.25, 0.75, 0.0])  # NaN reads 0
    td["action"] = torch.zeros(1)
    nxt = env.step(td)["next"]
    np.testing.assert_allclose(nxt["observation"][6:9], [0.25, 0.75, 1.0])
    assert env.counters["n_nonfinite_obs"] == 0
    plain = ParamAdaptEnv(lambda s: _Fake(), _Source(), RewardConfig())
    assert plain.obs_dim == env.obs_dim - 1


def test_extra_context_must_be_in_the_stats() -> None:
    env = ParamAdaptEnv(lambda s: _Fake(), _Source(), RewardConfig(), extra_context=["gapp"])
    with pytest.raises(ConfigError, match="extra_context.*'gapp'"):
        env.reset()
    with pytest.raises(ConfigError, match="extra_context must be distinct"):
        ParamAdaptEnv(lambda s: _Fake(), _Source(), extra_context=["gap", "gap"])


class _GapFake(_Fake):
    """Reports the scan index as ``wheel_v_gap`` too."""

    def step(self, scan: Any) -> StepResult:
        result = super().step(scan)
        result.stats["wheel_v_gap"] = result.stats["gap"]
        return result


def test_the_gap_penalty_in_the_env() -> None:
    reward = RewardConfig(w_gap=0.5, gap_m_s=1.5)
    # a pipeline without the wheel-speed gap: refused on the episode's first scan
    env = ParamAdaptEnv(lambda s: _Fake(), _Source(), reward)
    with pytest.raises(ConfigError, match=r"reward\.w_gap=0\.5.*'wheel_v_gap'"):
        env.reset()
    env = ParamAdaptEnv(lambda s: _GapFake(), _Source(), reward, info_keys=True)
    td = env.reset()
    # the fake's paper terms: r_res 0, r_ICP 0.005·(20 − 5) = 0.075, r_ratio 0.8, r_const 0
    want = {1: 0.0, 2: 0.5 * 0.5 / 1.5, 3: 0.5}  # gap = scan index: 1, 2, 3 m/s
    for k in (1, 2, 3):
        td["action"] = torch.zeros(1)
        nxt = env.step(td)["next"]
        assert env.last_info["reward_terms"]["p_gap"] == pytest.approx(want[k])
        assert float(nxt["info"]["p_gap"]) == pytest.approx(want[k])
        assert float(nxt["reward"]) == pytest.approx(0.875 - want[k])
        td = nxt


def test_the_race_env_schema_names_along_track() -> None:
    from adaptive_slam.trainers.schemas import register_configs

    register_configs()
    with initialize_config_module("adaptive_slam.conf", version_base="1.3"):
        cfg = compose("config", overrides=["env=race"])
        assert cfg.env.along_track is False  # off by default: the paper's state
        assert compose("config", overrides=["env=race", "env.along_track=true"]).env.along_track
        with pytest.raises(ConfigCompositionException) as info:
            compose("config", overrides=["env=race", "env.along_track=maybe"])
    assert "env.along_track" in f"{info.value} {info.value.__cause__}"


@pytest.mark.slow
def test_race_env_state_holds_the_along_track_checks() -> None:
    from adaptive_slam.envs.race import ALONG_TRACK_KEYS, make_race_env

    env = make_race_env(max_steps=12, seed=1, along_track=True)
    assert env.extra_context == ALONG_TRACK_KEYS
    n_params = len(env.param_specs)
    assert env.observation_spec["context"].shape == (env.score_dim + 2 + n_params,)
    td = env.reset()
    gaps = []
    for _ in range(12):
        td["action"] = torch.zeros(env.action_spec.shape)
        td = env.step(td)["next"]
        gaps.append(td["context"][env.score_dim : env.score_dim + 2].numpy().copy())
    gaps_arr = np.array(gaps)
    # the IMU check needs 11 scans (the reset's and 10 steps), the wheel check 6
    assert np.all(gaps_arr[:9, 0] == 0.0) and np.all(gaps_arr[:4, 1] == 0.0)
    assert gaps_arr[9, 0] > 0.0 and gaps_arr[4, 1] > 0.0
