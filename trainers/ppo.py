"""Multitask PPO on the shared temporal encoder: the keyframe and loop-trigger Bernoulli heads.

The multitask LiDAR-inertial paper (Sec. III-D) trains two Bernoulli policies with separate value
functions V^kf and V^lc on one shared encoder with PPO: γ = 0.99, λ = 0.95, clip 0.2, entropy
weight 0.01, gradient clipping at 1.0, Adam at 3e-4 linearly annealed to zero, minibatch 32, 10
epochs, Huber value loss, normalised advantages, and a joint objective J_kf + J_lc − λ_ent H.
Here one ``ClipPPOLoss`` covers both branches: the actor's ``CompositeDistribution`` gives the
joint ratio of the two heads, the critic writes ``state_value`` = [V_kf, V_lc] (..., 2) fitted to
the per-branch rewards [r^kf, r^lc] by GAE, so the per-branch advantages [A_kf, A_lc] multiply the
joint ratio and their sum is the paper's J_kf + J_lc.

Recurrence: the encoder's LSTM state is carried through the rollout by the env (a
``TransformedEnv`` with ``InitTracker`` and ``encoder_primer``), every stored transition holds the
state that was used when acting, and the loss re-evaluates each step from its stored state with a
gradient through that one step only — truncated BPTT of length 1, the common TorchRL recipe for
LSTM policies (the stored states are those of the policy that collected the batch, so they go
stale by the last epoch; the paper does not say how it trains through time). Minibatches are
shuffled transitions. Collection is a manual loop (``step_and_maybe_reset``), not a TorchRL
``Collector``: one env, batch 1, recurrent state and per-step logging are simpler that way.

The heads follow the env's action spec: the Bernoulli keyframe / loop heads with their two value
functions on an env with ``keyframe`` / ``loop`` actions (``KeyframeGateEnv``), or one Gaussian
head (``TanhNormal`` inside the bounds) with one value function on an env with a bounded
``action`` vector — the race env's incremental parameter updates, the same action SAC takes, with
the race track's IMU window and [c, parameters] as the encoder's tokens.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from adaptive_slam.modules import (
    BERNOULLI_ACTIONS,
    BernoulliHeads,
    GaussianHead,
    ScalarValueHead,
    SharedTemporalEncoder,
    ValueHeads,
    encoder_primer,
    encoder_tdmodule,
    ppo_actor_tdmodule,
    ppo_gaussian_actor_tdmodule,
    ppo_scalar_value_tdmodule,
    ppo_value_tdmodule,
)
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import InteractionType, set_composite_lp_aggregate, set_interaction_type
from torchrl.data import Bounded
from torchrl.envs import Compose, EnvBase, InitTracker, TransformedEnv
from torchrl.envs.utils import step_mdp
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value import GAE

from adaptive_slam.config_build import (
    NON_NEGATIVE,
    POSITIVE,
    UNIT,
    at_least,
    check_domains,
    domains,
    in_range,
)
from adaptive_slam.errors import ConfigError

from .checkpoint import FORMAT_VERSION, capture_rng_state
from .run_logger import RunLogger, env_last_info, step_row
from .scaffold import TrainerScaffold
from .signals import StopOnSignal

__all__ = ["PpoConfig", "PpoTrainer"]

log = logging.getLogger(__name__)

# Per-branch reward / done keys built for GAE from the env's reward_keyframe / reward_loop (GAE
# needs one shape for reward, done and value: (..., 2)).
REWARD_BRANCHES = "reward_branches"
DONE_BRANCHES = "done_branches"
TERMINATED_BRANCHES = "terminated_branches"

OBS_KEYS = (
    "imu",
    "imu_mask",
    "context",
    "action_mask",
    "recurrent_state_h",
    "recurrent_state_c",
    "is_init",
)


@domains(
    gamma=UNIT,
    lmbda=UNIT,
    clip_epsilon=POSITIVE,
    entropy_coef=NON_NEGATIVE,
    critic_coef=NON_NEGATIVE,
    max_grad_norm=POSITIVE,
    lr=POSITIVE,
    minibatch_size=at_least(1),
    epochs=at_least(1),
    frames_per_batch=at_least(1),
    d_model=at_least(1),
    n_heads=at_least(1),
    num_threads=in_range(-1024, 1024),
    bias_loss_coef=NON_NEGATIVE,
)
@dataclass
class PpoConfig:
    """Hyper-parameters of :class:`PpoTrainer` (the paper's values by default).

    ``lr`` is Adam's initial learning rate, annealed linearly to zero over the optimiser steps of
    the whole run (``run(total_frames)`` fixes their number). ``frames_per_batch`` is the rollout
    length L (the paper leaves it open), ``epochs`` passes over each batch in shuffled minibatches
    of ``minibatch_size`` transitions. ``loss_critic_type`` ``"smooth_l1"`` is the Huber loss;
    ``normalize_advantage`` standardises each branch's advantages over the whole batch (not per
    minibatch). ``d_model`` / ``n_heads`` size the shared encoder. ``bias_loss_coef`` weights an
    MSE of the encoder's IMU-bias readout against a ``"bias_target"`` entry of the env; it must stay
    0 on the 2D SLAM, whose motion tokens stand in for IMU samples and carry no bias to supervise
    (the paper's bias head is trained by its own IMU loss). ``num_threads``: as ``SacConfig``.
    ``imu_attends_context``: the encoder's IMU tokens also see the context token (the paper's
    "the two kinds attend to each other"; ``SharedTemporalEncoder``), so that the bias readout
    at the last IMU token reads the current context; off by default (the 2D runs' setting).
    """

    gamma: float = 0.99
    lmbda: float = 0.95
    clip_epsilon: float = 0.2
    entropy_coef: float = 0.01
    critic_coef: float = 1.0
    max_grad_norm: float = 1.0
    lr: float = 3e-4
    minibatch_size: int = 32
    epochs: int = 10
    frames_per_batch: int = 256
    loss_critic_type: str = "smooth_l1"
    normalize_advantage: bool = True
    d_model: int = 64
    n_heads: int = 4
    seed: int = 0
    device: str = "cpu"
    num_threads: int = 1
    bias_loss_coef: float = 0.0
    imu_attends_context: bool = False

    def __post_init__(self) -> None:
        check_domains(self, "ppo")
        if self.d_model % self.n_heads:
            raise ConfigError(
                f"ppo.d_model ({self.d_model}) must be divisible by ppo.n_heads ({self.n_heads})"
            )


class PpoTrainer(TrainerScaffold):
    """PPO for an env with ``imu`` / ``imu_mask`` / ``context`` observations and either Binary
    ``keyframe`` and ``loop`` actions with ``reward_keyframe`` / ``reward_loop`` entries
    (``KeyframeGateEnv``: the Bernoulli heads) or a bounded ``action`` vector (the race env:
    the Gaussian head; :attr:`heads_kind` says which).

    Pass the bare env: the trainer wraps it as ``TransformedEnv(env, InitTracker + encoder
    primer)`` (:attr:`env`; the bare one is :attr:`base_env`). Sizes come from the env's specs.
    Actor and critic share one ``SharedTemporalEncoder`` (both losses shape it). ``collect`` takes
    ``frames_per_batch`` steps, carrying the env and the LSTM state across batches; ``update`` runs
    GAE (per branch) and the epochs of clipped-PPO minibatch steps; :meth:`run` chains them.
    Seeding, threads, checkpoints and the run's signals: :class:`~.scaffold.TrainerScaffold`.
    """

    algorithm = "ppo"
    counter = "frames"

    def __init__(
        self,
        env: EnvBase,
        config: PpoConfig,
        logger: RunLogger | None = None,
        checkpoint_dir: Path | None = None,
    ) -> None:
        self.config = config
        self._setup(config, logger, checkpoint_dir)
        self.base_env = env
        missing = [k for k in ("imu", "context") if k not in env.observation_spec.keys()]
        if missing:
            raise ConfigError(
                f"PpoTrainer needs observations {missing} in the env's spec (an IMU window: "
                f"env=race or env=slam2d_keyframe)"
            )
        actions = set(env.full_action_spec.keys())
        if set(BERNOULLI_ACTIONS) <= actions:
            self.heads_kind = "bernoulli"
            self.action_names: tuple[str, ...] = BERNOULLI_ACTIONS
        elif "action" in actions and isinstance(env.action_spec, Bounded):
            self.heads_kind = "gaussian"
            self.action_names = ("action",)
        else:
            raise ConfigError(
                f"PpoTrainer needs actions {list(BERNOULLI_ACTIONS)} or a bounded 'action', "
                f"the env has {sorted(actions)}"
            )
        imu_dim = int(env.observation_spec["imu"].shape[-1])
        context_dim = int(env.observation_spec["context"].shape[-1])
        self.encoder = SharedTemporalEncoder(
            imu_dim,
            context_dim,
            d_model=config.d_model,
            n_heads=config.n_heads,
            imu_attends_context=config.imu_attends_context,
        )
        policy_dim = self.encoder.policy_readout.out_features
        self.heads: BernoulliHeads | GaussianHead
        self.value_heads: ValueHeads | ScalarValueHead
        self.action_dim = 2
        if self.heads_kind == "bernoulli":
            self.heads = BernoulliHeads(policy_dim)
            self.value_heads = ValueHeads(policy_dim)
        else:
            self.action_dim = int(env.action_spec.shape[-1])
            self.heads = GaussianHead(policy_dim, self.action_dim)
            self.value_heads = ScalarValueHead(policy_dim)
        self.encoder.to(self.device)
        self.heads.to(self.device)
        self.value_heads.to(self.device)
        self.env = TransformedEnv(env, Compose(InitTracker(), encoder_primer(self.encoder)))
        self.env.set_seed(config.seed)

        # tensordict 0.14's default, forced: per-head log-probs that ClipPPOLoss sums itself.
        with set_composite_lp_aggregate(False):
            if isinstance(self.heads, BernoulliHeads):
                assert isinstance(self.value_heads, ValueHeads)
                # an env with an "action_mask" (LioGateEnv) marks the points a head does not
                # decide: their logits are held constant there (see ppo_actor_tdmodule)
                masked = "action_mask" in env.observation_spec.keys()
                self.actor = ppo_actor_tdmodule(
                    self.encoder, self.heads, mask_key="action_mask" if masked else None
                )
                self.critic = ppo_value_tdmodule(self.encoder, self.value_heads)
            else:
                assert isinstance(self.value_heads, ScalarValueHead)
                spec = env.action_spec.to(self.device)
                self.actor = ppo_gaussian_actor_tdmodule(self.encoder, self.heads, spec)
                self.critic = ppo_scalar_value_tdmodule(self.encoder, self.value_heads)
            self.loss = ClipPPOLoss(
                self.actor,
                self.critic,
                clip_epsilon=config.clip_epsilon,
                entropy_coeff=config.entropy_coef,
                critic_coeff=config.critic_coef,
                loss_critic_type=config.loss_critic_type,
                # advantages are standardised once per batch in update(), as configured
                normalize_advantage=False,
            )
        self.gae = GAE(
            gamma=config.gamma,
            lmbda=config.lmbda,
            value_network=self.critic,
            deactivate_vmap=True,  # nn.LSTM has no vmap batching rule
        )
        if self.heads_kind == "bernoulli":
            self.gae.set_keys(
                reward=REWARD_BRANCHES, done=DONE_BRANCHES, terminated=TERMINATED_BRANCHES
            )
        self.bias_module = encoder_tdmodule(self.encoder, out_keys={"bias": "bias"})
        # loss.parameters() de-duplicates the shared encoder's parameters
        self.params = [p for p in self.loss.parameters() if p.requires_grad]
        self.optim = torch.optim.Adam(self.params, lr=config.lr)
        self.generator = torch.Generator().manual_seed(config.seed)

        self.frames = 0
        self.batches = 0
        self.optim_steps = 0
        self.anneal_steps: int | None = None  # optimiser steps over which lr goes to zero
        self.episodes = 0
        self.episode_steps = 0
        self.episode_return = 0.0
        self._td: TensorDictBase | None = None
        # the current episode's actions: a resumed trainer replays them (see load)
        self._episode_actions: list[dict[str, torch.Tensor]] = []
        self._resume_actions: list[dict[str, torch.Tensor]] = []
        self._episode_start_env: dict[str, Any] = {}  # the env's carried values at its reset
        self._step_keys: tuple[Any, ...] = (
            *OBS_KEYS,
            "bias_target",
            "action",
            *(("action_log_prob",) if self.heads_kind == "gaussian" else ()),
            ("next", "imu"),
            ("next", "imu_mask"),
            ("next", "context"),
            ("next", "recurrent_state_h"),
            ("next", "recurrent_state_c"),
            ("next", "is_init"),
            ("next", "reward"),
            ("next", "reward_keyframe"),
            ("next", "reward_loop"),
            ("next", "done"),
            ("next", "terminated"),
            ("next", "truncated"),
        )
        self._imu_dim, self._context_dim = imu_dim, context_dim

    # --- acting ----------------------------------------------------------------------------------
    def act(self, td: TensorDictBase, deterministic: bool = False) -> TensorDictBase:
        """Sample (or, ``deterministic``, take the mode of) the actions on ``td``, writing the
        encoder outputs, the heads' parameters, the actions with log-probs and the next LSTM
        state: both Bernoulli actions at ``("action", name)`` and the env's root ``keyframe`` /
        ``loop`` keys, or the Gaussian head's ``"action"``."""
        if self.heads_kind == "bernoulli":
            mode = InteractionType.MODE if deterministic else InteractionType.RANDOM
        else:
            mode = InteractionType.DETERMINISTIC if deterministic else InteractionType.RANDOM
        with torch.no_grad(), set_interaction_type(mode), set_composite_lp_aggregate(False):
            td = self.actor(td.to(self.device))
        if self.heads_kind == "bernoulli":
            for name in BERNOULLI_ACTIONS:
                td.set(name, td.get(("action", name)))
        return td

    # --- collect ---------------------------------------------------------------------------------
    def _reset(self) -> TensorDictBase:
        self.episode_steps = 0
        self.episode_return = 0.0
        self._episode_actions = []
        self._episode_start_env = self._env_state()
        return self.env.reset()

    def collect(self) -> TensorDictBase:
        """``frames_per_batch`` env steps with the current policy; returns the stacked batch
        (batch size (frames_per_batch,)) with the per-branch reward / done entries GAE reads.
        Episode ends are logged and the env reset; the env and LSTM state carry over to the next
        batch."""
        steps = []
        for _ in range(self.config.frames_per_batch):
            if self._td is None:
                self._td = self._reset()
            td = self.act(self._td)
            out, nxt = self.env.step_and_maybe_reset(td)
            self._episode_actions.append(
                {name: out.get(name).detach().to("cpu").clone() for name in self.action_names}
            )
            steps.append(out.select(*self._step_keys, strict=False).clone())
            self.frames += 1
            self.episode_steps += 1
            reward = float(out["next", "reward"].sum())
            self.episode_return += reward
            done = bool(out["next", "done"].any())
            if self.logger is not None:
                probs: dict[str, Any] = (
                    {
                        f"p_{name}": float(
                            torch.sigmoid(out["params", name, "logits"]).reshape(-1)[0]
                        )
                        for name in BERNOULLI_ACTIONS
                    }
                    if self.heads_kind == "bernoulli"
                    else {"action": out["action"]}
                )
                self.logger.log_step(
                    step_row(
                        env_last_info(self.env),
                        step=self.frames,
                        episode=self.episodes,
                        episode_step=self.episode_steps,
                        reward=reward,
                        **probs,
                    )
                )
            if done:
                if self.logger is not None:
                    self.logger.log_episode({"episode": self.episodes, "end_step": self.frames})
                self.episodes += 1
                self.episode_steps = 0
                self.episode_return = 0.0
                self._episode_actions = []  # step_and_maybe_reset started the next episode
                self._episode_start_env = self._env_state()
            self._td = nxt
        batch = TensorDict.stack(steps).to(self.device)
        if self.heads_kind != "bernoulli":
            return batch
        nxt_td: TensorDictBase = batch.get("next")
        nxt_td.set(
            REWARD_BRANCHES,
            torch.cat([nxt_td.get("reward_keyframe"), nxt_td.get("reward_loop")], dim=-1),
        )
        shape = (*batch.batch_size, 2)
        nxt_td.set(DONE_BRANCHES, nxt_td.get("done").expand(shape).clone())
        nxt_td.set(TERMINATED_BRANCHES, nxt_td.get("terminated").expand(shape).clone())
        return batch

    # --- update ----------------------------------------------------------------------------------
    def _lr(self) -> float:
        if self.anneal_steps is None or self.anneal_steps <= 0:
            return self.config.lr
        return self.config.lr * max(0.0, 1.0 - self.optim_steps / self.anneal_steps)

    def update(self, batch: TensorDictBase) -> dict[str, float]:
        """GAE on the batch (per branch), advantage standardisation, then ``epochs`` passes of
        shuffled minibatches: clipped-PPO loss, gradient clipping at ``max_grad_norm``, Adam with
        the annealed learning rate. Returns mean loss statistics and the batch's returns."""
        cfg = self.config
        with torch.no_grad(), set_composite_lp_aggregate(False):
            self.gae(batch)
        adv = batch.get("advantage")
        if cfg.normalize_advantage:
            # per branch over the batch; a branch whose advantages are all equal becomes zeros
            adv = (adv - adv.mean(0, keepdim=True)) / (adv.std(0, keepdim=True) + 1e-8)
            batch.set("advantage", adv)
        n = batch.batch_size[0]
        reports: list[dict[str, float]] = []
        for _ in range(cfg.epochs):
            order = torch.randperm(n, generator=self.generator).to(self.device)
            for start in range(0, n, cfg.minibatch_size):
                reports.append(
                    self._minibatch_step(batch[order[start : start + cfg.minibatch_size]])
                )
        self.batches += 1
        stats = {k: float(np.mean([r[k] for r in reports])) for k in reports[0]}
        nxt = batch.get("next")
        stats.update(
            {
                "lr": self._lr(),
                "optim_steps": self.optim_steps,
                "batches": self.batches,
                "frames": self.frames,
                "reward": float(nxt.get("reward").mean()),
            }
        )
        if self.heads_kind == "gaussian":
            stats["value_target"] = float(batch.get("value_target").mean())
            return stats
        stats.update(
            {
                "reward_keyframe": float(nxt.get("reward_keyframe").mean()),
                "reward_loop": float(nxt.get("reward_loop").mean()),
                "value_target_keyframe": float(batch.get("value_target")[..., 0].mean()),
                "value_target_loop": float(batch.get("value_target")[..., 1].mean()),
                "keyframe_rate": float(batch.get(("action", "keyframe")).mean()),
                "loop_rate": float(batch.get(("action", "loop")).mean()),
            }
        )
        return stats

    def _minibatch_step(self, mb: TensorDictBase) -> dict[str, float]:
        cfg = self.config
        lr = self._lr()
        for group in self.optim.param_groups:
            group["lr"] = lr
        with set_composite_lp_aggregate(False):
            out = self.loss(mb)
        total = out["loss_objective"] + out["loss_critic"] + out["loss_entropy"]
        report = {
            "loss_objective": float(out["loss_objective"].detach()),
            "loss_critic": float(out["loss_critic"].detach()),
            "loss_entropy": float(out["loss_entropy"].detach()),
            "entropy": float(out["entropy"].detach().mean()),
            "kl_approx": float(out["kl_approx"].detach().mean()) if "kl_approx" in out else 0.0,
            "clip_fraction": (
                float(out["clip_fraction"].detach().mean()) if "clip_fraction" in out else 0.0
            ),
        }
        if cfg.bias_loss_coef > 0:
            if "bias_target" not in mb.keys():
                raise ConfigError(
                    "ppo.bias_loss_coef > 0 needs a 'bias_target' observation; this env has none"
                )
            bias = self.bias_module(mb.select(*OBS_KEYS, strict=False).clone(False)).get("bias")
            bias_loss = F.mse_loss(bias, mb.get("bias_target"))
            total = total + cfg.bias_loss_coef * bias_loss
            report["loss_bias"] = float(bias_loss.detach())
        self.optim.zero_grad(set_to_none=True)
        total.backward()
        grad_norm = torch.nn.utils.clip_grad_norm_(self.params, cfg.max_grad_norm)
        self.optim.step()
        self.optim_steps += 1
        report["grad_norm"] = float(grad_norm)
        report["loss_total"] = float(total.detach())
        return report

    def planned_optim_steps(self, total_frames: int) -> int:
        """Optimiser steps of a run of ``total_frames`` frames (whole batches)."""
        cfg = self.config
        n_batches = math.ceil(total_frames / cfg.frames_per_batch)
        per_epoch = math.ceil(cfg.frames_per_batch / cfg.minibatch_size)
        return n_batches * cfg.epochs * per_epoch

    # --- loop ------------------------------------------------------------------------------------
    def run(
        self, total_frames: int, on_batch: Callable[[int], None] | None = None
    ) -> dict[str, Any]:
        """Collect and update batch after batch until :attr:`frames` reaches ``total_frames`` (a
        global count, whole batches; a resumed trainer continues), the learning rate annealed to
        zero at the last optimiser step; checkpoint at the end when a ``checkpoint_dir`` is set.
        ``on_batch(frames)`` is called after each batch. A SIGINT / SIGTERM ends the loop after
        the current batch's update (:attr:`interrupted`, the summary's ``"interrupted"`` and
        ``"signal"``). Closes the logger with the summary."""
        return self.run_loop(total_frames, on_batch)

    def _run(
        self,
        stopper: StopOnSignal,
        total_frames: int,
        on_batch: Callable[[int], None] | None = None,
    ) -> dict[str, Any]:
        t0 = time.perf_counter()
        self.anneal_steps = self.planned_optim_steps(total_frames)
        frames0, steps0 = self.frames, self.optim_steps
        last: dict[str, float] = {}
        collect_s = update_s = 0.0
        while self.frames < total_frames and not stopper.stopped:
            t1 = time.perf_counter()
            batch = self.collect()
            t2 = time.perf_counter()
            last = self.update(batch)
            collect_s += t2 - t1
            update_s += time.perf_counter() - t2
            if self.logger is not None:
                self.logger.log_update(last)
            if on_batch is not None:
                on_batch(self.frames)
        self.interrupted = stopper.name
        wall = time.perf_counter() - t0
        if self.checkpoint_dir is not None:
            self.save_checkpoint(self.checkpoint_dir / "last")
        summary: dict[str, Any] = {
            "algorithm": "ppo",
            "frames": self.frames,
            "run_frames": self.frames - frames0,
            "batches": self.batches,
            "optim_steps": self.optim_steps,
            "grad_steps": self.optim_steps,
            "grad_steps_per_s": (self.optim_steps - steps0) / update_s if update_s else math.nan,
            "env_steps_per_s": (self.frames - frames0) / collect_s if collect_s else math.nan,
            "final_lr": self._lr(),
            "episodes_finished": self.episodes,
            "run_wall_time_s": wall,
            **{f"last_{k}": v for k, v in last.items() if k.startswith("loss_")},
        }
        return summary

    # --- checkpoints -----------------------------------------------------------------------------
    def spec(self) -> dict[str, Any]:
        """What a checkpoint must share with the trainer that loads it: the algorithm, the env's
        class and observation sizes, and the encoder's sizes."""
        return {
            "algorithm": "ppo",
            "env": type(self.base_env).__name__,
            "heads": self.heads_kind,
            "action_dim": self.action_dim,
            "imu_dim": self._imu_dim,
            "context_dim": self._context_dim,
            "d_model": self.config.d_model,
            "n_heads": self.config.n_heads,
            "imu_attends_context": self.config.imu_attends_context,
        }

    def state_dict(self) -> dict[str, Any]:
        """Networks, optimiser, counters, the minibatch generator, the global RNG states, the
        current episode's actions and observation (with the LSTM state) and the logger's episode
        state, with the format version and :meth:`spec`."""
        return {
            "format": FORMAT_VERSION,
            "spec": self.spec(),
            "encoder": self.encoder.state_dict(),
            "heads": self.heads.state_dict(),
            "value_heads": self.value_heads.state_dict(),
            "optim": self.optim.state_dict(),
            "counters": {
                "frames": self.frames,
                "batches": self.batches,
                "optim_steps": self.optim_steps,
                "anneal_steps": self.anneal_steps,
                "episodes": self.episodes,
                "episode_steps": self.episode_steps,
                "episode_return": self.episode_return,
            },
            "generator": self.generator.get_state(),
            "rng": capture_rng_state(),
            "episode": {
                "start_env": self._episode_start_env,
                "actions": [dict(a) for a in self._episode_actions],
            },
            "last_observation": None if self._td is None else self._td.to("cpu").clone(),
            # what the env keeps for deployment (LioGateEnv: its statistics and gate settings)
            "env_record": self.base_env.record() if hasattr(self.base_env, "record") else {},
            "logger": None if self.logger is None else self.logger.state(),
            "config": asdict(self.config),
        }

    def _meta(self) -> dict[str, Any]:
        return {"frames": self.frames, "optim_steps": self.optim_steps, "episodes": self.episodes}

    def save_checkpoint(self, path: Path) -> Path:
        """Write ``state.pt`` (:meth:`state_dict`) and ``meta.json`` into ``path`` atomically,
        after flushing the logger's CSVs. PPO is on-policy: there is no buffer to keep."""
        return super().save_checkpoint(path)

    @classmethod
    def load(
        cls,
        path: Path,
        env: EnvBase,
        config: PpoConfig,
        logger: RunLogger | None = None,
        checkpoint_dir: Path | None = None,
    ) -> PpoTrainer:
        """Rebuild a trainer on ``env`` (bare, as for ``__init__``) and restore a checkpoint. The
        env's SLAM state is rebuilt by replaying the current episode's actions on a fresh episode
        of the same seed (``seed + episodes``); the trainer then acts on the saved observation and
        LSTM state, so the next batch equals the one the saved trainer would have collected. A
        ``logger`` in the checkpoint's own run dir continues its CSVs. A checkpoint that is not one
        or was written for another env or encoder raises
        :class:`~adaptive_slam.errors.InputFormatError` naming ``path``."""
        state = cls._read(path)
        trainer = cls(env, config, logger, checkpoint_dir)
        return cls._from_checkpoint(path, state, trainer, logger)

    def _restore(self, path: Path, state: dict[str, Any]) -> None:
        self.encoder.load_state_dict(state["encoder"])
        self.heads.load_state_dict(state["heads"])
        self.value_heads.load_state_dict(state["value_heads"])
        self.optim.load_state_dict(state["optim"])
        c = state["counters"]
        self.frames = int(c["frames"])
        self.batches = int(c["batches"])
        self.optim_steps = int(c["optim_steps"])
        self.anneal_steps = None if c["anneal_steps"] is None else int(c["anneal_steps"])
        self.episodes = int(c["episodes"])
        self.generator.set_state(state["generator"])
        self._resume_actions = list(state["episode"]["actions"])

    def _resume_env(self, path: Path, state: dict[str, Any]) -> None:
        self.env.set_seed(self.config.seed + self.episodes)
        saved = state.get("last_observation")
        if saved is not None:
            # the race env's parameters carry over episodes: back to their value at the reset
            self._restore_env_state(state["episode"].get("start_env", {}))
            self._replay_episode(self._resume_actions, saved)
            self.episode_return = float(state["counters"]["episode_return"])
        self._resume_actions = []

    def _replay_episode(
        self, actions: list[dict[str, torch.Tensor]], saved: TensorDictBase
    ) -> None:
        """Reset the env and step it with ``actions`` (nothing stored or logged), then act on the
        saved observation and LSTM state ``saved``."""
        log.info("resume: replaying %d steps of episode %d", len(actions), self.episodes)
        td = self._reset()
        for action in actions:
            for name, value in action.items():
                td.set(name, value.to(self.device))
            td = step_mdp(self.env.step(td), keep_other=False)
            self._episode_actions.append(dict(action))
        self.episode_steps = len(actions)
        same = all(
            torch.equal(td.get(key).to("cpu"), saved.get(key).to("cpu"))
            for key in ("imu", "context")
            if key in td.keys() and key in saved.keys()
        )
        if not same:
            log.warning(
                "resume: the replayed episode's observation differs from the checkpoint's "
                "(the env is not deterministic?): continuing from the checkpoint's"
            )
        self._td = saved.to(self.device)
