"""The keyframe / loop-trigger gate environment and the Slam2D decision hooks it drives."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pytest
import torch
from tensordict import TensorDictBase
from torchrl.envs.utils import check_env_specs

from adaptive_slam.envs.keyframe_gate import (
    CONTEXT_FIELDS,
    TOKEN_FIELDS,
    KeyframeGateEnv,
    KeyframeRewardConfig,
)
from adaptive_slam.envs.sources import SimulatedHallwaySource
from adaptive_slam.errors import AdaptiveSlamError
from adaptive_slam.sim import make_room_and_hallway, simulate_run
from adaptive_slam.slam2d import LoopClosureConfig, Slam2D, Slam2DConfig, TrackingConfig

CTX = {name: i for i, name in enumerate(CONTEXT_FIELDS)}


@dataclass
class Episode:
    """Per step: the observation the decision was taken on, the step's info, the next output."""

    env: KeyframeGateEnv
    observations: list[TensorDictBase] = field(default_factory=list)
    infos: list[dict[str, Any]] = field(default_factory=list)
    outputs: list[TensorDictBase] = field(default_factory=list)


def run_episode(env: KeyframeGateEnv, keyframe: float, loop: float) -> Episode:
    """One episode under a constant policy."""
    episode = Episode(env)
    td = env.reset()
    while True:
        episode.observations.append(td.clone())
        td["keyframe"] = torch.tensor([keyframe])
        td["loop"] = torch.tensor([loop])
        out = env.step(td)["next"]
        episode.infos.append(dict(env.last_info))
        episode.outputs.append(out.clone())
        if bool(out["done"]):
            return episode
        td = out


@pytest.fixture(scope="module")
def skip_all() -> Episode:
    """The whole hallway loop with every scan skipped and every loop search requested."""
    env = KeyframeGateEnv(SimulatedHallwaySource(seed=0), t_max=4)
    return run_episode(env, keyframe=0.0, loop=1.0)


@pytest.fixture(scope="module")
def keep_all() -> Episode:
    """60 scans of the hallway, every scan kept, no loop search ever."""
    reward = KeyframeRewardConfig(alpha1=3.0, alpha2=0.5, alpha3=2.0, alpha4=0.7, beta=0.3)
    env = KeyframeGateEnv(SimulatedHallwaySource(seed=0, max_scans=60), reward=reward)
    return run_episode(env, keyframe=1.0, loop=0.0)


# --- specs --------------------------------------------------------------------------------------


def test_check_env_specs_and_sizes() -> None:
    env = KeyframeGateEnv(SimulatedHallwaySource(seed=1, max_scans=25), t_max=8, max_steps=10)
    check_env_specs(env, seed=1)
    obs = env.observation_spec
    assert obs["imu"].shape == (8, len(TOKEN_FIELDS)) == (8, 6)
    assert obs["imu_mask"].shape == (8,) and obs["imu_mask"].dtype == torch.bool
    assert obs["context"].shape == (len(CONTEXT_FIELDS),) == (12,)
    for key in ("keyframe", "loop"):
        spec = env.action_spec[key]
        assert spec.shape == (1,) and spec.dtype == torch.float32
        # what a Bernoulli head samples is in the spec
        sample = torch.distributions.Bernoulli(logits=torch.zeros(1)).sample()
        assert spec.is_in(sample)
    rollout = env.rollout(100, break_when_any_done=True)
    assert rollout.shape == (10,)  # truncated by max_steps
    assert bool(rollout["next", "truncated"][-1]) and not bool(rollout["next", "terminated"][-1])


# --- keyframe decisions ---------------------------------------------------------------------------


def test_always_keep_makes_every_scan_a_keyframe(keep_all: Episode) -> None:
    assert len(keep_all.infos) == 59  # the first of 60 scans is the initial keyframe
    assert len(keep_all.env.slam.keyframes) == 60 == keep_all.env.slam.counters["n_scans"]
    assert not any(info["forced"] for info in keep_all.infos)
    assert bool(keep_all.outputs[-1]["terminated"])


def test_always_skip_keeps_only_the_first_and_the_forced(skip_all: Episode) -> None:
    env, infos = skip_all.env, skip_all.infos
    assert len(infos) == 311  # one hallway loop: 312 scans
    forced = [info for info in infos if info["forced"]]
    assert len(env.slam.keyframes) == 1 + len(forced)
    assert all(info["keyframe"] == info["forced"] for info in infos)
    assert {info["forced_reason"] for info in forced} == {"max_motion"}
    # the safety rule fires at 3 × 0.3 m: 0.12 m steps → every 8th scan, about 39 over the loop
    assert all(info["motion_m"] >= 0.9 or info["motion_rad"] >= 0.78 for info in forced)
    assert all(
        info["motion_m"] < 0.9 and info["motion_rad"] < 0.78 for info in infos if not info["forced"]
    )
    assert 30 <= len(forced) <= 45
    # the observation announced every forced keyframe before the decision
    flags = [float(obs["context"][CTX["forced_keyframe"]]) for obs in skip_all.observations]
    assert flags == [float(info["forced"]) for info in infos]
    # position error is evaluation only, and small on the simulated loop
    assert np.nanmax([info["position_error_m"] for info in infos]) < 0.2


def test_two_stage_rule_matches_the_built_in_keyframes() -> None:
    """With ``two_stage`` and an always-skip policy, the keyframes are exactly the built-in rule's
    (the paper's K = K^H ∪ ...), so the trajectory equals Slam2D's own without loop closure."""
    config = Slam2DConfig(loop_closure=LoopClosureConfig(enabled=False))
    env = KeyframeGateEnv(
        SimulatedHallwaySource(seed=2, max_scans=100), slam_config=config, two_stage=True
    )
    episode = run_episode(env, keyframe=0.0, loop=0.0)
    reference = Slam2D(config)
    for scan in simulate_run(make_room_and_hallway(0), n_scans=100, seed=2).scans:
        reference.step(scan)
    assert len(env.slam.keyframes) == len(reference.keyframes) > 10
    assert {i["forced_reason"] for i in episode.infos if i["keyframe"]} == {"heuristic"}
    np.testing.assert_array_equal(env.slam.trajectory().poses, reference.trajectory().poses)


# --- observation ----------------------------------------------------------------------------------


def test_imu_mask_counts_scans_since_last_keyframe(skip_all: Episode, keep_all: Episode) -> None:
    t_max = skip_all.env.t_max
    expected = 1  # the first candidate follows the initial keyframe
    n_capped = 0
    for obs, info in zip(skip_all.observations, skip_all.infos, strict=True):
        mask = obs["imu_mask"]
        assert int(mask.sum()) == min(expected, t_max)
        assert bool(mask[-1]) and (not bool(mask[0]) or expected >= t_max)  # left-padded
        assert float(obs["context"][CTX["steps_since_keyframe"]]) * t_max == pytest.approx(expected)
        # padded rows are zero, valid rows carry the match's inlier ratio
        imu = obs["imu"]
        assert torch.all(imu[~mask] == 0)
        assert float(imu[-1, TOKEN_FIELDS.index("inlier_ratio")]) == pytest.approx(info["quality"])
        n_capped += expected > t_max
        expected = 1 if info["keyframe"] else expected + 1
    assert n_capped > 0  # the cap at T_max was exercised
    assert all(int(obs["imu_mask"].sum()) == 1 for obs in keep_all.observations)


def test_motion_token_is_the_icp_increment(keep_all: Episode) -> None:
    """With every scan kept the single token's increment equals the context's motion since the
    last keyframe, and dt is the scan period (2.5 Hz)."""
    for obs in keep_all.observations[1:]:
        tok, ctx = obs["imu"][-1], obs["context"]
        assert float(torch.hypot(tok[0], tok[1])) == pytest.approx(float(ctx[0]), abs=1e-5)
        assert abs(float(tok[2])) == pytest.approx(float(ctx[1]), abs=1e-5)
        assert float(tok[TOKEN_FIELDS.index("dt_s")]) == pytest.approx(0.4)
        assert 0.09 < float(ctx[0]) < 0.15  # 0.12 m per scan on the simulated route


# --- reward ---------------------------------------------------------------------------------------


def test_keyframe_reward_matches_hand_computation(keep_all: Episode) -> None:
    cfg = keep_all.env.reward_config
    for obs, info, out in zip(keep_all.observations, keep_all.infos, keep_all.outputs, strict=True):
        ctx = obs["context"]
        # the reward uses exactly what the observation showed: ‖Δp‖, |Δθ|, q
        assert float(ctx[CTX["motion_m"]]) == pytest.approx(info["motion_m"], abs=1e-6)
        assert float(ctx[CTX["motion_rad"]]) == pytest.approx(info["motion_rad"], abs=1e-6)
        assert float(ctx[CTX["quality"]]) == pytest.approx(info["quality"], abs=1e-6)
        by_hand = 3.0 * info["motion_m"] + 0.5 * info["motion_rad"] + 2.0 * info["quality"] - 0.7
        assert info["reward_keyframe"] == pytest.approx(by_hand)
        assert info["reward_loop"] == 0.0  # no search requested
        assert float(out["reward"]) == pytest.approx(by_hand, abs=1e-5)
        assert float(out["reward_keyframe"]) == pytest.approx(by_hand, abs=1e-5)
    assert cfg.keyframe_reward(False, 0.8, 0.3, 1.0) == 0.0  # a skip earns nothing


def test_loop_reward_and_skip_reward(skip_all: Episode) -> None:
    beta = skip_all.env.reward_config.beta
    for info in skip_all.infos:
        expected_lc = float(info["loop_triggered"]) * (float(info["loop_closed"]) - beta)
        assert info["reward_loop"] == pytest.approx(expected_lc)
        if not info["keyframe"]:
            assert info["reward_keyframe"] == 0.0
        assert info["reward"] == pytest.approx(info["reward_keyframe"] + info["reward_loop"])
    cfg = KeyframeRewardConfig()
    assert cfg.loop_reward(True, True) == pytest.approx(1.0 - 0.2)
    assert cfg.loop_reward(True, False) == pytest.approx(-0.2)
    assert cfg.loop_reward(False, False) == 0.0
    assert KeyframeRewardConfig(r_max=0.5).keyframe_reward(True, 2.0, 0.0, 1.0) == 0.5


def test_over_budget_penalty() -> None:
    reward = KeyframeRewardConfig(keyframes_per_m=1.0, over_budget_penalty=0.25)
    env = KeyframeGateEnv(SimulatedHallwaySource(seed=0, max_scans=20), reward=reward)
    episode = run_episode(env, keyframe=1.0, loop=0.0)
    # 0.12 m per scan: more than 1 + 1/m · travel keyframes from the second kept scan on
    assert all(info["over_budget"] for info in episode.infos)
    info = episode.infos[3]
    plain = reward.keyframe_reward(True, info["motion_m"], info["motion_rad"], info["quality"])
    assert info["reward_keyframe"] == pytest.approx(plain - 0.25)


# --- loop decisions -------------------------------------------------------------------------------


def test_loop_action_zero_never_searches(keep_all: Episode) -> None:
    assert keep_all.env.slam.counters["n_loop_attempts"] == 0
    assert not any(info["loop_triggered"] for info in keep_all.infos)
    # ... although candidates were in range (the route starts near where it turns back)
    assert max(info["n_loop_candidates"] for info in keep_all.infos) > 0


def test_loop_action_one_searches_on_the_hallway_loop(skip_all: Episode) -> None:
    env, infos = skip_all.env, skip_all.infos
    triggered = [info for info in infos if info["loop_triggered"]]
    assert env.slam.counters["n_loop_attempts"] > 0 and triggered
    # a search runs only at a keyframe with a candidate in range
    assert all(info["keyframe"] and info["n_loop_candidates"] > 0 for info in triggered)
    assert all(
        info["loop_triggered"] for info in infos if info["keyframe"] and info["n_loop_candidates"]
    )
    assert sum(info["loop_closed"] for info in infos) == env.slam.counters["n_loop_closures"]


# --- Slam2D hooks ---------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def hallway_scans() -> list[Any]:
    return simulate_run(make_room_and_hallway(0), seed=0).scans


def test_step_equals_track_and_commit_with_the_built_in_rule(hallway_scans: list[Any]) -> None:
    plain, split = Slam2D(), Slam2D()
    for scan in hallway_scans:
        a = plain.step(scan)
        tracked = split.track(scan)
        b = split.commit(tracked, keyframe=None if tracked.first else tracked.keyframe_rule)
        np.testing.assert_array_equal(a.pose, b.pose)
        assert a.stats["is_keyframe"] == b.stats["is_keyframe"]
    np.testing.assert_array_equal(plain.trajectory().poses, split.trajectory().poses)
    assert len(plain.keyframes) == len(split.keyframes) > 50
    assert plain.counters == split.counters
    assert plain.counters["n_loop_closures"] >= 1  # the built-in schedule still closes the loop


def test_explicit_loop_decision_overrides_a_disabled_loop_closure(
    hallway_scans: list[Any],
) -> None:
    config = Slam2DConfig(tracking=TrackingConfig(mode="scan2scan"))  # loop closure off here
    off, on = Slam2D(config), Slam2D(config)
    for scan in hallway_scans:
        off.step(scan)
        on.step(scan, loop=True)
    assert off.counters["n_loop_attempts"] == 0
    assert on.counters["n_loop_attempts"] > 0
    assert len(off.keyframes) == len(on.keyframes)


def test_track_and_commit_must_alternate(hallway_scans: list[Any]) -> None:
    slam = Slam2D()
    first = slam.track(hallway_scans[0])
    assert first.first and first.keyframe_rule
    with pytest.raises(AdaptiveSlamError, match="not committed"):
        slam.track(hallway_scans[1])
    slam.commit(first)
    with pytest.raises(AdaptiveSlamError, match="not the pending"):
        slam.commit(first)
    second = slam.track(hallway_scans[1])
    assert second.motion == pytest.approx(second.pose)  # relative to the keyframe at the origin
    result = slam.commit(second, keyframe=True, loop=False)
    assert result.stats["is_keyframe"] and len(slam.keyframes) == 2
