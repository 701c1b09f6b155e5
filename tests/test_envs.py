"""ParamAdaptEnv on the 2D SLAM and the simulated hallway, on a fake 3D pipeline, and the 2D
constrainability score it observes."""

from __future__ import annotations

import logging
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from torchrl.envs.utils import check_env_specs

from adaptive_slam.datasets.log import ScanLog
from adaptive_slam.envs import (
    INFO_KEYS,
    ParamAdaptEnv,
    RewardConfig,
    ScanLogSource,
    SimulatedHallwaySource,
    pose_increment,
)
from adaptive_slam.errors import ConfigError
from adaptive_slam.geometry import se3
from adaptive_slam.icp2d.constrainability import (
    constrainability_and_eigenvalues,
    constrainability_score,
    normal_matrix_2d,
)
from adaptive_slam.icp2d.target import TargetCloud
from adaptive_slam.pipeline import ParamSpec, StepResult, clamp_params, missing_stats_keys
from adaptive_slam.slam2d.slam import Slam2D

# 2D: a scan has ~360 points and an ICP takes ~1 ms (cost_to_ms measured on the hallway)
REWARD_2D = RewardConfig(n_low=50, cost_to_ms=6.5e-4)
MAX_SCANS = 40


def _slam_env(**kwargs: Any) -> ParamAdaptEnv:
    source = kwargs.pop("source", None) or SimulatedHallwaySource(seed=0, max_scans=MAX_SCANS)
    return ParamAdaptEnv(lambda _: Slam2D(), source, REWARD_2D, **kwargs)


# --- 2D constrainability ---
def test_normal_matrix_by_hand() -> None:
    # p2pl p = (2, 0), n = (0, 1): J = [p × n, n_x, n_y] = [2, 0, 1]
    h = normal_matrix_2d([[2.0, 0.0]], [[0.0, 1.0]])
    np.testing.assert_allclose(h, [[4, 0, 2], [0, 0, 0], [2, 0, 1]])
    # p2p q = (1, 2): rows [−q_y, 1, 0] = [−2, 1, 0] and [q_x, 0, 1] = [1, 0, 1]
    h = normal_matrix_2d(p2p_points=[[1.0, 2.0]])
    np.testing.assert_allclose(h, [[5, -2, 1], [-2, 1, 0], [1, 0, 1]])
    # the score of both together: C = diag = [4 + 5, 0 + 1, 1 + 1] → [1, 1/2, 1]
    c = constrainability_score([[2.0, 0.0]], [[0.0, 1.0]], [[1.0, 2.0]])
    np.testing.assert_allclose(c, [1.0, 0.5, 1.0])
    assert np.all(constrainability_score() == 0.0)  # nothing matched: fully degenerate


def _corridor(noise: float, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    x = np.arange(-10.0, 10.0, 0.05)
    walls = np.concatenate([np.column_stack([x, np.full_like(x, y)]) for y in (-1.0, 1.0)])
    return walls + rng.normal(0.0, noise, walls.shape)


def test_straight_corridor_is_weak_along_its_axis() -> None:
    pts = _corridor(0.01)
    normals = TargetCloud(pts).normals  # PCA normals of the noisy walls
    c, eig = constrainability_and_eigenvalues(pts, normals)
    assert c[0] == 1.0 and c[2] == 1.0  # rotation block (1-d) and the across-corridor axis
    assert c[1] < 0.02  # along the corridor: Σ n_x² ≈ 0
    assert eig[0] / eig[2] < 1e-3 and np.all(np.diff(eig) >= 0)
    # a 4 m × 3 m box, 100 points a wall: Σ n_x² ≈ Σ n_y² ≈ 200 (corners blur a few normals)
    s = np.arange(0.0, 1.0, 0.01)
    walls = [np.column_stack([4 * s - 2, np.full_like(s, y)]) for y in (-1.5, 1.5)]
    walls += [np.column_stack([np.full_like(s, x), 3 * s - 1.5]) for x in (-2.0, 2.0)]
    box = np.concatenate(walls)
    c_box = constrainability_score(box, TargetCloud(box).normals)
    assert c_box[1] == pytest.approx(1.0, abs=0.05) and c_box[2] == pytest.approx(1.0, abs=0.05)


def test_rotation_length_option() -> None:
    pts = _corridor(0.0)
    normals = np.column_stack([np.zeros(len(pts)), np.sign(pts[:, 1])])  # exact wall normals
    # C^θ = Σ (p × n)² = Σ p_x² (n = (0, ±1)); ‖C^t‖∞ = N; c^θ = C^θ / (C^θ + N·L²)
    c_theta = float(np.sum(pts[:, 0] ** 2))
    for length in (1.0, 5.0):
        c = constrainability_score(pts, normals, rotation_length_m=length)
        assert c[0] == pytest.approx(c_theta / (c_theta + len(pts) * length**2))
        assert c[1] == 0.0 and c[2] == 1.0
    with pytest.raises(ConfigError, match="rotation_length_m"):
        constrainability_score(pts, normals, rotation_length_m=0.0)


# --- the stats schema of Slam2D ---
def test_slam2d_stats_schema() -> None:
    source = SimulatedHallwaySource(seed=0, max_scans=12)
    source.reset(0)
    slam = Slam2D()
    assert (slam.score_dim, slam.pose_dim) == (3, 3)
    results = []
    while (item := source.next()) is not None:
        results.append(slam.step(item[0]))
    for k, result in enumerate(results):
        s = result.stats
        assert missing_stats_keys(s) == []
        assert isinstance(s["icp_time_ms"], float) and isinstance(s["compute_cost"], float)
        assert isinstance(s["residual"], float) and isinstance(s["healthy"], bool)
        assert all(isinstance(s[key], int) for key in ("n_down", "n_match", "iterations"))
        assert s["constrainability"].shape == (3,) and s["hessian_eigenvalues"].shape == (3,)
        assert np.all((s["constrainability"] >= 0) & (s["constrainability"] <= 1))
        assert np.all(np.diff(s["hessian_eigenvalues"]) >= 0)
        if k == 0:  # the first scan registers nothing (its score is against itself)
            assert math.isnan(s["residual"]) and s["iterations"] == 0
            continue
        assert s["compute_cost"] == s["n_down"] * s["iterations"]
        assert s["residual"] == s["final_error_m"] and 0 < s["residual"] < 0.05
        assert 0 < s["n_match"] <= s["n_down"] and s["healthy"]


# --- the environment on Slam2D ---
@pytest.mark.parametrize("context", ["constrainability", "eigenvalues"])
def test_check_env_specs(context: str) -> None:
    env = _slam_env(context=context, info_keys=True, seed=0)
    check_env_specs(env)
    assert env.observation_spec["observation"].shape == (3 + 3 + 5,)
    assert env.action_spec.shape == (5,)
    assert set(env.observation_spec["info"].keys()) == set(INFO_KEYS)


def test_obs_dims() -> None:
    names = ["max_correspondence_distance_m", "max_iterations"]
    assert _slam_env(param_names=names).obs_dim == 3 + 3 + 2
    assert _slam_env(param_names=names, include_params_in_obs=False).obs_dim == 3 + 3
    assert _slam_env(pose_obs="none").obs_dim == 3 + 5
    with pytest.raises(ConfigError, match="voxel"):
        _slam_env(param_names=["voxel_m"])
    with pytest.raises(ConfigError, match="context"):
        _slam_env(context="raw")


def test_action_moves_parameter_by_its_step_then_clamps(caplog: pytest.LogCaptureFixture) -> None:
    name = "max_correspondence_distance_m"
    env = _slam_env(param_names=[name], seed=1)
    td = env.reset()
    start = env.pipeline.params[name]
    assert start == 0.5
    td["action"] = torch.tensor([1.0])
    td = env.step(td)["next"]
    assert env.pipeline.params[name] == start + 0.05  # exactly one step
    assert td["observation"][-1].item() == pytest.approx(2 * (0.55 - 0.1) / 1.9 - 1)
    value, n_clamped = 0.55, 0  # the same float sums: 0.55 + 29·0.05 reaches the high end, 2.0
    with caplog.at_level(logging.DEBUG, logger="adaptive_slam.envs.param_adapt"):
        for _ in range(30):
            n_clamped += value + 0.05 > 2.0
            value = min(value + 0.05, 2.0)
            td["action"] = torch.tensor([1.0])
            td = env.step(td)["next"]
    assert env.pipeline.params[name] == 2.0
    assert env.last_info["clamped"] == [name] and env.counters["n_clamped"] == n_clamped >= 1
    assert any("outside" in r.getMessage() for r in caplog.records)
    td["action"] = torch.tensor([-1.0])
    env.step(td)
    assert env.pipeline.params[name] == pytest.approx(1.95)


def test_integer_parameter_accumulates_fractional_steps() -> None:
    env = _slam_env(param_names=["max_iterations"])
    td = env.reset()
    applied = []
    for _ in range(3):
        td["action"] = torch.tensor([0.4])
        td = env.step(td)["next"]
        applied.append(env.pipeline.params["max_iterations"])
    assert applied == [30.0, 31.0, 31.0]  # 30.4 → 30, 30.8 → 31, 31.2 → 31


def test_random_rollout_rewards_finite_and_bounded() -> None:
    env = _slam_env(info_keys=True, seed=2)
    torch.manual_seed(0)
    td = env.rollout(30)
    reward = td["next", "reward"]
    assert reward.shape == (30, 1)
    assert torch.isfinite(reward).all() and (reward.abs() <= 1.0).all()
    assert torch.isfinite(td["next", "observation"]).all()
    # ground truth for loggers only: the aligned position error of a working SLAM is small
    err = td["next", "info", "position_error_m"]
    assert torch.isfinite(err).all() and err.max() < 0.5
    assert env.last_info["position_error_m"] == pytest.approx(err[-1].item(), abs=1e-6)


def test_ground_truth_never_reaches_observation_or_reward() -> None:
    class NoTruth(ScanLogSource):
        def next(self) -> tuple[Any, dict[str, Any]] | None:
            item = super().next()
            return None if item is None else (item[0], {"timestamp": item[1]["timestamp"]})

    sim = SimulatedHallwaySource(seed=4, max_scans=12)
    sim.reset(4)
    assert sim.run is not None
    log = ScanLog(sim.run.scans, path=Path("hallway"))  # the same scans with and without truth
    runs = []
    for source in (ScanLogSource(log, sim.run.ground_truth), NoTruth(log)):
        env = ParamAdaptEnv(lambda _: Slam2D(), source, REWARD_2D)
        td = env.reset()
        obs, rewards = [td["observation"]], []
        for k in range(10):
            td["action"] = torch.full((5,), 0.5 if k % 2 else -0.5)
            td = env.step(td)["next"]
            obs.append(td["observation"])
            rewards.append(td["reward"])
        runs.append((torch.stack(obs), torch.stack(rewards), env.last_info["position_error_m"]))
    assert torch.equal(runs[0][0], runs[1][0]) and torch.equal(runs[0][1], runs[1][1])
    assert runs[0][2] is not None and runs[1][2] is None


def test_episode_end_and_parameter_carry() -> None:
    name = "keyframe_distance_m"
    for carry, expected in ((True, 0.3 + 5 * 0.05), (False, 0.3)):
        source = SimulatedHallwaySource(seed=0, max_scans=6)
        env = ParamAdaptEnv(
            lambda _: Slam2D(), source, REWARD_2D, param_names=[name], carry_params=carry
        )
        td = env.reset()
        for k in range(5):  # 6 scans: the reset takes one, the 5th step exhausts the source
            td["action"] = torch.tensor([1.0])
            out = env.step(td)["next"]
            assert out["truncated"].item() == (k == 4) and not out["terminated"].item()
            td = out
        env.reset()
        assert env.pipeline.params[name] == pytest.approx(expected)
    env = _slam_env(max_steps=3)
    td = env.rollout(10, break_when_any_done=True)
    assert td.shape == (3,) and td["next", "truncated"][-1].item()


def test_seeded_envs_repeat() -> None:
    def run(seed: int) -> torch.Tensor:
        env = _slam_env(param_names=["max_iterations"], seed=seed)
        td = env.reset()
        obs = [td["observation"]]
        for _ in range(5):
            td["action"] = torch.tensor([1.0])
            td = env.step(td)["next"]
            obs.append(td["observation"])
        return torch.stack(obs)

    assert torch.equal(run(7), run(7))
    assert not torch.equal(run(7), run(8))  # a different seed: different sensor noise


# --- a fake SE(3) pipeline: the env knows no more than the protocol ---
class _Fake3D:
    """Moves 1 m along its x axis and turns 0.1 rad about z per scan; scans say what to report."""

    score_dim = 6
    pose_dim = 6
    param_space = (
        ParamSpec("voxel_m", 0.1, 2.0, 0.1),
        ParamSpec("max_iterations", 1, 50, 1, integer=True),
    )

    def __init__(self, start: np.ndarray) -> None:
        self.pose = start.copy()
        self._params = {"voxel_m": 1.0, "max_iterations": 10.0}

    @property
    def params(self) -> dict[str, float]:
        return dict(self._params)

    def set_params(self, **values: float) -> dict[str, float]:
        applied, _ = clamp_params(self.param_space, values)
        self._params.update(applied)
        return applied

    def step(self, scan: str) -> StepResult:
        stats: dict[str, Any] = {
            "icp_time_ms": 5.0,
            "compute_cost": 5.0,
            "residual": math.nan if scan == "nan" else 0.1,
            "n_down": 1000,
            "n_match": 800,
            "iterations": 5,
            "constrainability": np.full(6, 0.5),
            "hessian_eigenvalues": np.arange(6.0),
            "healthy": scan == "ok",
        }
        if scan == "skip":
            return StepResult(self.pose.copy(), stats, skipped=True)
        self.pose = self.pose @ se3.from_xyz_ypr([1.0, 0.0, 0.0], 0.1)
        return StepResult(self.pose.copy(), stats)


class _Source3D:
    def __init__(self, scans: list[str]) -> None:
        self.scans = scans
        self.k = 0
        self.start = se3.from_xyz_ypr([10.0, 5.0, 1.0], 0.5)

    def reset(self, seed: int | None = None) -> None:
        self.k = 0

    def next(self) -> tuple[Any, dict[str, Any]] | None:
        if self.k >= len(self.scans):
            return None
        self.k += 1
        gt = self.start @ se3.from_xyz_ypr([self.k - 1.0, 0.0, 0.0], 0.0)  # no turn: error grows
        return self.scans[self.k - 1], {"gt_pose": gt, "timestamp": 0.1 * self.k}

    def initial_pose(self) -> np.ndarray:
        return self.start


def test_fake_se3_pipeline() -> None:
    source = _Source3D(["ok", "ok", "skip", "nan", "ok", "ok"])
    env = ParamAdaptEnv(
        lambda s: _Fake3D(s.initial_pose()),
        source,
        RewardConfig(time_source="wall"),
        info_keys=True,
    )
    check_env_specs(env)
    assert env.obs_dim == 6 + 6 + 2 and env.action_spec.shape == (2,)
    env = ParamAdaptEnv(
        lambda s: _Fake3D(s.initial_pose()),
        source,
        RewardConfig(time_source="wall"),
        info_keys=True,
    )  # a fresh env: the check's random actions carried its parameters
    td = env.reset()
    steps = []
    for _ in range(5):
        td["action"] = torch.tensor([1.0, -1.0])
        td = env.step(td)["next"]
        steps.append(td)
    inc = steps[0]["observation"][:6].numpy()
    np.testing.assert_allclose(inc, [1, 0, 0, 0, 0, 0.1], atol=1e-6)  # [dx, dy, dz, rotvec]
    # ok: r_ICP 0.005·15 + r_ratio 0.8 (first step: no differences) = 0.875
    assert steps[0]["reward"].item() == pytest.approx(0.875)
    assert steps[1]["reward"].item() == 0.0 and steps[1]["info", "skipped"].item() == 1.0
    assert torch.equal(steps[1]["observation"][:12], steps[0]["observation"][:12])
    assert steps[2]["reward"].item() == -1.0 and steps[2]["info", "invalid"].item() == 1.0
    assert env.counters["n_skipped"] == 1 and env.counters["n_invalid"] == 1
    assert steps[4]["truncated"].item()
    # SE(3): no alignment; the estimate turns 0.1 rad a step while the truth drives straight
    assert steps[0]["info", "position_error_m"].item() == pytest.approx(1.0, abs=1e-5)
    assert env.pipeline.params == {"voxel_m": pytest.approx(1.5), "max_iterations": 5.0}
    np.testing.assert_allclose(
        pose_increment(np.eye(4), se3.from_xyz_ypr([1.0, 2.0, 3.0], 0.2)), [1, 2, 3, 0, 0, 0.2]
    )


def test_source_with_one_scan_is_rejected() -> None:
    with pytest.raises(ConfigError, match="fewer than 2 scans"):
        ParamAdaptEnv(lambda s: _Fake3D(s.initial_pose()), _Source3D(["ok"])).reset()


def test_race_env_engine_override_is_checked() -> None:
    # env.frontend.engine replaces the frontend file's registration engine; a wrong name is
    # refused (naming the key and the choices) before the prior map is surveyed
    from adaptive_slam.envs.race import make_race_env

    with pytest.raises(ConfigError, match=r"env\.frontend\.engine='gcip'.*gicp"):
        make_race_env(frontend={"engine": "gcip"})


def test_race_env_motion_prior_override_is_checked() -> None:
    # env.frontend.motion_prior replaces the frontend file's motion prior; a wrong name is
    # refused before the prior map is surveyed
    from adaptive_slam.envs.race import make_race_env

    with pytest.raises(ConfigError, match=r"env\.frontend.*motion_prior.*imu.*'kalman'"):
        make_race_env(frontend={"motion_prior": "kalman"})


@pytest.mark.slow
def test_race_env_observes_the_imu_window() -> None:
    # the race env's simulated 100 Hz IMU as the shared encoder's tokens: the samples since the
    # previous scan (10 at 10 Hz scans), newest last and left-padded; c and the parameters as
    # the context; the flat observation is unchanged by it
    from adaptive_slam.envs.race import make_race_env

    env = make_race_env(max_steps=3, seed=1)
    spec = env.observation_spec
    assert spec["imu"].shape == (16, 6) and spec["imu_mask"].shape == (16,)
    n_params = len(env.param_specs)
    assert spec["context"].shape == (env.score_dim + n_params,)
    td = env.reset()
    assert not td["imu_mask"].any()  # nothing before the first scan
    td["action"] = torch.zeros(env.action_spec.shape)
    nxt = env.step(td)["next"]
    mask = nxt["imu_mask"]
    assert int(mask.sum()) == 10 and bool(mask[-10:].all())
    imu = nxt["imu"][mask]
    assert torch.all(nxt["imu"][~mask] == 0)
    # the accelerometer reads the specific force: about +g on z for a car on the ground
    assert 8.0 < float(imu[:, 2].mean()) < 11.5
    obs = nxt["observation"]
    np.testing.assert_allclose(nxt["context"][: env.score_dim], obs[6 : 6 + env.score_dim])
    np.testing.assert_allclose(nxt["context"][env.score_dim :], obs[6 + env.score_dim :])
    # the same lap gives the same samples (the IMU has its own seeded stream)
    env.set_seed(1)
    td2 = env.reset()
    td2["action"] = torch.zeros(env.action_spec.shape)
    assert torch.equal(env.step(td2)["next", "imu"], nxt["imu"])
