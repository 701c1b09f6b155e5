"""The training loops on the 2D SLAM: online SAC (inline and thread learner, checkpoint/resume),
multitask PPO on the keyframe gate, the static baseline, and the run logger's files."""

from __future__ import annotations

import csv
import json
import math
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from adaptive_slam.trainers import (
    OnlineSacTrainer,
    PpoConfig,
    PpoTrainer,
    RunLogger,
    SacConfig,
    StaticController,
    atomic_dir,
    flatten_row,
    run_controller,
    run_static,
)

from adaptive_slam.envs import ParamAdaptEnv, RewardConfig, SimulatedHallwaySource
from adaptive_slam.envs.keyframe_gate import KeyframeGateEnv
from adaptive_slam.errors import ConfigError, InputFormatError
from adaptive_slam.slam2d.slam import Slam2D

# 2D: a scan has ~360 points and an ICP takes ~1 ms (as tests/test_envs.py)
REWARD_2D = RewardConfig(n_low=50, cost_to_ms=6.5e-4)
MAX_SCANS = 40
SUMMARY_KEYS = {
    "steps",
    "episodes",
    "failed_episodes",
    "mean_reward",
    "mean_compute_cost",
    "mean_icp_ms",
    "grad_steps",
    "grad_steps_per_s",
    "wall_time_s",
}


@pytest.fixture(autouse=True)
def _one_thread() -> None:
    torch.set_num_threads(1)


def _slam_env(max_scans: int = MAX_SCANS) -> ParamAdaptEnv:
    source = SimulatedHallwaySource(seed=0, max_scans=max_scans)
    return ParamAdaptEnv(lambda _: Slam2D(), source, REWARD_2D)


def _sac_config(**overrides: Any) -> SacConfig:
    base: dict[str, Any] = {
        "batch_size": 16,
        "warm_start_steps": 8,
        "warm_start_action": "zero",
        "learning_starts": 16,
        "hidden": (32, 32),
        "utd_ratio": 2.5,
        "seed": 3,
    }
    base.update(overrides)
    return SacConfig(**base)


def _read_csv(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as handle:
        return list(csv.DictReader(handle))


# --- online SAC -----------------------------------------------------------------------------------
def test_sac_inline_run_warm_start_and_logs(tmp_path: Path) -> None:
    logger = RunLogger(tmp_path / "run")
    trainer = OnlineSacTrainer(_slam_env(), _sac_config(), logger, tmp_path / "ckpt")
    summary = trainer.run(30)
    # zero-action warm start: updates begin once its 8 scans AND 16 transitions are in:
    # scans 16..30, 2.5 each
    assert trainer.grad_steps == int(15 * 2.5) == summary["grad_steps"]
    updates = _read_csv(tmp_path / "run" / "updates.csv")
    assert min(int(r["step"]) for r in updates) == 16
    for row in updates:
        for key in ("loss_actor", "loss_qvalue", "loss_alpha", "alpha", "entropy"):
            assert math.isfinite(float(row[key]))
    steps = _read_csv(tmp_path / "run" / "steps.csv")
    assert len(steps) == 30
    expected = {
        "step",
        "episode",
        "reward",
        "phase",
        "action_0",
        "params.max_iterations",
        "reward_terms.r_res",
        "stats.constrainability_0",
        "stats.icp_time_ms",
        "stats.compute_cost",
        "position_error_m",
        "distance_m",
    }
    assert expected <= set(steps[0])
    # the warm start acts with zeros: the parameters do not move before scan 9
    assert {r["phase"] for r in steps[:8]} == {"warm_start"}
    assert all(float(r["action_0"]) == 0.0 for r in steps[:8])
    assert len({r["params.max_correspondence_distance_m"] for r in steps[:8]}) == 1
    episodes = _read_csv(tmp_path / "run" / "episodes.csv")
    assert {"return", "failed", "n_steps", "mean_compute_cost", "mean_icp_ms"} <= set(episodes[0])
    saved = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert SUMMARY_KEYS <= set(saved) and saved["steps"] == 30 and saved["grad_steps"] == 37
    assert saved["grad_steps_per_s"] > 0
    for name in ("params.png", "rewards.png", "position_error.png", "compute.png"):
        assert (tmp_path / "run" / name).stat().st_size > 0
    assert (tmp_path / "ckpt" / "last" / "state.pt").exists()


def test_sac_thread_learner_publishes_weights() -> None:
    trainer = OnlineSacTrainer(_slam_env(), _sac_config(learner="thread", publish_every=2))
    trainer.collect(20)
    before = [p.clone() for p in trainer.acting_actor.parameters()]
    trainer.start_learner()
    deadline = time.monotonic() + 20.0
    while trainer.publishes < 2 and time.monotonic() < deadline:
        time.sleep(0.01)
    trainer.stop_learner()
    assert trainer.grad_steps >= 4 and trainer.publishes >= 2
    assert any(
        not torch.equal(a, b)
        for a, b in zip(before, trainer.acting_actor.parameters(), strict=True)
    )
    # the trained and the acting actor agree after the final publish
    for a, b in zip(trainer.actor.parameters(), trainer.acting_actor.parameters(), strict=True):
        assert torch.equal(a, b)
    summary = trainer.run(26)  # the loop itself with the thread: starts, steps, stops
    assert summary["total_steps"] == 26 and summary["learner"] == "thread"


def test_sac_checkpoint_resume_is_identical(tmp_path: Path) -> None:
    config = _sac_config()
    first = OnlineSacTrainer(_slam_env(), config)
    first.run(20)
    first.save_checkpoint(tmp_path / "ckpt")
    obs = first._td
    assert obs is not None
    sampled = first.policy(obs.clone())["action"]
    mode = first.policy(obs.clone(), deterministic=True)["action"]
    losses = first.update(3)

    resumed = OnlineSacTrainer.load(tmp_path / "ckpt", _slam_env(), config)
    assert (resumed.total_steps, resumed.grad_steps, len(resumed.rb)) == (20, 12, 20)
    assert torch.equal(resumed.policy(obs.clone())["action"], sampled)
    assert torch.equal(resumed.policy(obs.clone(), deterministic=True)["action"], mode)
    assert resumed.update(3) == losses
    # the env's parameter values travel with the checkpoint
    assert resumed.env._theta == pytest.approx(first.env._theta)  # type: ignore[attr-defined]
    assert resumed.run(24)["total_steps"] == 24


def test_sac_evaluate_is_deterministic() -> None:
    trainer = OnlineSacTrainer(_slam_env(), _sac_config(warm_start_steps=0))
    a = trainer.evaluate(4)
    b = trainer.evaluate(4)
    assert a["steps"] == 4 and a["mean_reward"] == b["mean_reward"]
    assert len(trainer.rb) == 0 and trainer.grad_steps == 0


# --- PPO -----------------------------------------------------------------------------------------
def test_ppo_tiny_run_on_keyframe_gate(tmp_path: Path) -> None:
    env = KeyframeGateEnv(SimulatedHallwaySource(seed=0, max_scans=MAX_SCANS), t_max=8)
    config = PpoConfig(frames_per_batch=32, epochs=2, minibatch_size=16)
    trainer = PpoTrainer(env, config, RunLogger(tmp_path / "run", plots=False), tmp_path / "ck")
    before = {n: p.detach().clone() for n, p in trainer.loss.named_parameters()}
    batch = trainer.collect()
    assert batch.batch_size == (32,)
    assert batch["next", "reward_branches"].shape == (32, 2)
    assert batch["recurrent_state_h"].shape == (32, 1, config.d_model)
    # the state stored with step t+1 is the one the encoder produced at step t (unless reset)
    carried = ~batch["is_init"][1:, 0]
    assert torch.equal(
        batch["recurrent_state_h"][1:][carried], batch["next", "recurrent_state_h"][:-1][carried]
    )
    trainer.frames = 0  # let run() collect its own two batches
    summary = trainer.run(64)
    assert summary["batches"] == 2 and summary["optim_steps"] == 2 * 2 * 2
    updates = _read_csv(tmp_path / "run" / "updates.csv")
    for row in updates:
        for key in ("loss_objective", "loss_critic", "loss_entropy", "entropy"):
            assert math.isfinite(float(row[key]))
    lrs = [float(r["lr"]) for r in updates]
    assert lrs[0] < config.lr and lrs[-1] < lrs[0] and summary["final_lr"] == 0.0
    changed = {
        n for n, p in trainer.loss.named_parameters() if not torch.equal(p.detach(), before[n])
    }
    assert any("lstm" in n for n in changed) and any("keyframe_head" in n for n in changed)
    assert any("loop_value" in n for n in changed)
    assert not any("bias_head" in n for n in changed)  # no supervision in 2D
    assert (tmp_path / "ck" / "last" / "state.pt").exists()
    resumed = PpoTrainer.load(tmp_path / "ck" / "last", env, config)
    assert resumed.optim_steps == trainer.optim_steps
    for a, b in zip(resumed.encoder.parameters(), trainer.encoder.parameters(), strict=True):
        assert torch.equal(a, b)


# --- static baseline -----------------------------------------------------------------------------
def test_static_run_keeps_parameters(tmp_path: Path) -> None:
    env = _slam_env(max_scans=12)
    start = dict(env.pipeline.params)
    summary = run_static(env, 15, RunLogger(tmp_path / "run", plots=False))
    assert dict(env.pipeline.params) == start
    assert summary["steps"] == 15 and summary["episodes"] == 2 and summary["grad_steps"] == 0
    steps = _read_csv(tmp_path / "run" / "steps.csv")
    assert {r["params.max_iterations"] for r in steps} == {str(start["max_iterations"])}
    td = StaticController(env).act(env.reset())
    assert torch.equal(td["action"], torch.zeros(5))


# --- logger and checkpoint helpers --------------------------------------------------------------
def test_flatten_row() -> None:
    row = flatten_row(
        {
            "a": {"b": 1.5, "c": np.array([1.0, 2.0])},
            "flag": True,
            "none": None,
            "names": ["x", "y"],
            "t": torch.tensor([3.0]),
        }
    )
    assert row["a.b"] == 1.5 and row["a.c_0"] == 1.0 and row["a.c_1"] == 2.0
    assert row["flag"] == 1 and math.isnan(float(row["none"])) and row["names"] == "x;y"
    assert row["t_0"] == 3.0


def test_run_logger_episodes_failures_and_late_columns(tmp_path: Path) -> None:
    logger = RunLogger(tmp_path, plots=True, fail_threshold_m=1.0)
    for i in range(5):
        row: dict[str, Any] = {
            "step": i + 1,
            "reward": 0.5,
            "position_error_m": 0.4 * i,  # 0, 0.4, 0.8, 1.2 (fails at step 4), 1.6
            "gt_pose": np.array([float(i), 0.0, 0.0]),
            "stats": {"compute_cost": 10.0, "icp_time_ms": 2.0},
        }
        if i == 3:
            row["late_key"] = 7  # a column that appears only later
        logger.log_step(row)
    episode = logger.log_episode()
    assert episode["failed"] == 1 and episode["first_failure_step"] == 4
    assert episode["first_failure_distance_m"] == 3.0 and episode["distance_m"] == 4.0
    assert episode["return"] == 2.5 and episode["mean_icp_ms"] == 2.0
    logger.log_step({"step": 6, "reward": float("nan")})
    logger.log_update({"grad_steps": 12, "grad_steps_per_s": 99.0, "loss": 1.0})
    summary = logger.close({"extra": "x"})
    assert summary["episodes"] == 2 and summary["complete_episodes"] == 1
    assert summary["failed_episodes"] == 1 and summary["grad_steps"] == 12
    assert summary["extra"] == "x" and summary["mean_reward"] == 0.5
    steps = _read_csv(tmp_path / "steps.csv")
    assert steps[3]["late_key"] == "7" and steps[0]["late_key"] == ""
    saved = json.loads((tmp_path / "summary.json").read_text())  # strict JSON: no NaN
    assert saved["extra"] == "x"
    assert (tmp_path / "position_error.png").exists()


def test_atomic_dir_keeps_the_old_checkpoint_on_failure(tmp_path: Path) -> None:
    target = tmp_path / "ckpt"
    with atomic_dir(target) as tmp:
        (tmp / "a.txt").write_text("one")
    with pytest.raises(RuntimeError), atomic_dir(target) as tmp:
        (tmp / "a.txt").write_text("two")
        raise RuntimeError("crash mid-save")
    assert (target / "a.txt").read_text() == "one"
    with atomic_dir(target) as tmp:
        (tmp / "b.txt").write_text("three")
    assert sorted(p.name for p in target.iterdir()) == ["b.txt"]
    assert [p.name for p in tmp_path.iterdir()] == ["ckpt"]  # no temp dirs left


def test_sac_paper_warm_start_learns_from_policy_actions(tmp_path: Path) -> None:
    # the paper's warm start: the policy acts while standing still and learning begins after
    # learning_starts transitions (batches drawn with replacement), not after a full batch
    config = _sac_config(warm_start_action="policy", learning_starts=4, batch_size=64)
    trainer = OnlineSacTrainer(_slam_env(), config, RunLogger(tmp_path / "run", plots=False))
    trainer.run(12)
    assert trainer.grad_steps == int(9 * 2.5)  # scans 4..12
    steps = _read_csv(tmp_path / "run" / "steps.csv")
    assert {r["phase"] for r in steps[:8]} == {"warm_start"}
    assert any(float(r["action_0"]) != 0.0 for r in steps[:8])
    assert len({r["params.max_correspondence_distance_m"] for r in steps[:8]}) > 1
    with pytest.raises(ConfigError, match="warm_start_action"):
        _sac_config(warm_start_action="none")
    with pytest.raises(ConfigError, match="learning_starts"):
        _sac_config(learning_starts=0)


def test_max_episodes_stops_both_loops(tmp_path: Path) -> None:
    # episodes of 12 scans: the static loop and the SAC loop stop when the 2nd episode ends,
    # long before total_steps (the paper's protocol counts laps, not scans)
    summary = run_controller(
        _slam_env(max_scans=12),
        StaticController(_slam_env(max_scans=12)),
        1000,
        RunLogger(tmp_path / "static", plots=False),
        max_episodes=2,
    )
    # 12 scans make 11 steps (the reset consumes the first)
    assert summary["steps"] == 22 and summary["episodes_finished"] == 2
    episodes = _read_csv(tmp_path / "static" / "episodes.csv")
    assert [int(r["end_step"]) for r in episodes] == [11, 22]
    trainer = OnlineSacTrainer(_slam_env(max_scans=12), _sac_config())
    sac = trainer.run(1000, max_episodes=2)
    assert trainer.episodes == 2 and trainer.total_steps == 22 and sac["total_steps"] == 22


# --- the race env's controllers on the shared encoder ------------------------------------------
@pytest.mark.slow
def test_encoder_controllers_on_the_race_resume_from_their_checkpoints(tmp_path: Path) -> None:
    # SAC with the shared encoder and PPO's Gaussian head read the race env's IMU window; both go
    # through the shared scaffold's checkpoint: a resumed trainer acts and updates as the saved one
    from adaptive_slam.envs.race import make_race_env

    env = make_race_env(max_steps=5, seed=2)
    tiny = {"batch_size": 4, "warm_start_steps": 2, "learning_starts": 2, "utd_ratio": 1.0}
    sac = _sac_config(network="shared_encoder", d_model=8, n_heads=2, **tiny)
    first = OnlineSacTrainer(env, sac)
    first.run(7)
    assert first.grad_steps > 0 and first.spec()["network"] == "shared_encoder"
    first.save_checkpoint(tmp_path / "sac")
    obs = first._td
    assert obs is not None and "imu" in obs.keys()
    mode = first.policy(obs.clone(), deterministic=True)["action"]
    losses = first.update(2)
    resumed = OnlineSacTrainer.load(tmp_path / "sac", env, sac)
    assert torch.equal(resumed.policy(obs.clone(), deterministic=True)["action"], mode)
    assert resumed.update(2) == losses
    with pytest.raises(InputFormatError, match="checkpoint of"):  # an MLP trainer does not fit
        OnlineSacTrainer.load(tmp_path / "sac", env, _sac_config(**tiny))

    ppo = PpoConfig(frames_per_batch=6, minibatch_size=3, epochs=1, d_model=8, n_heads=2)
    trainer = PpoTrainer(env, ppo, checkpoint_dir=tmp_path / "ppo")
    assert trainer.heads_kind == "gaussian"
    summary = trainer.run(6)
    assert summary["frames"] == 6 and math.isfinite(summary["last_loss_objective"])
    batch = trainer.collect()
    again = PpoTrainer.load(tmp_path / "ppo" / "last", env, ppo)
    assert again.frames == 6 and again.spec()["heads"] == "gaussian"
    assert torch.equal(again.collect().get("action"), batch.get("action"))
