"""Online SAC that learns while it deploys: the racing paper's adaptive LiDAR front-end controller.

The racing paper (Sec. II, implementation details) trains SAC with automatic temperature tuning
*during* deployment: at every scan the actor proposes an incremental parameter update (one env
step per scan), the transition goes into a replay buffer, and "learning proceeds asynchronously at
a slower optimization rate" (its updates run at 100 Hz against 10 Hz scans). Here the learner is
either ``"inline"`` — after each scan, ``utd_ratio`` gradient steps on average (fractional credit
accumulates), fully deterministic for a given seed — or ``"thread"`` — a background thread that
updates continuously from the buffer and publishes the actor's weights to the acting copy every
``publish_every`` gradient steps, which is how the paper deploys it but not bit-reproducible
(the interleaving of the two threads decides which weights act on which scan and which transitions
a batch can contain). A warm start mirrors the paper's 5 s standstill at 10 Hz ("a 5-second warm
start while the car is stationary to expose the agent to a fixed local scene, allowing it to
improve from early policy-driven interactions"): during the first ``warm_start_steps`` scans the
policy acts (``warm_start_action="policy"``, the paper) or the parameters stay put
(``"zero"``), and gradient steps begin once ``learning_starts`` transitions are stored — batches
are drawn with replacement, so learning starts within the standstill, long before the buffer
holds ``batch_size`` transitions (with ``"zero"`` it waits for the end of the warm start).

Networks (``network``): ``"mlp"``, the paper's spectrally normalised perceptrons on the flat
``observation`` (pose feature, c, parameters); or ``"shared_encoder"``, the multitask paper's
shared temporal encoder (attention + LSTM) under the same actor and critics, reading the env's
IMU window as tokens and [c, parameters] as the context token (the race env's ``imu`` /
``imu_mask`` / ``context``). The actor and each critic have their own encoder, and each decision
is encoded from a zero LSTM state: the replay buffer samples transitions out of order, so a
carried state would be stale (the window already spans the scan period). That variant computes
the loss with TorchRL's ``SACLoss`` itself (``deactivate_vmap``: ``nn.LSTM`` has no ``vmap``
rule); the MLP keeps the faster :class:`~.sac_fast.PlainSacLoss`.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from enum import Enum
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import torch
from adaptive_slam.modules import (
    QCritic,
    SacActor,
    SharedTemporalEncoder,
    sac_actor_tdmodule,
    sac_encoder_actor_tdmodule,
    sac_encoder_qvalue_tdmodule,
    sac_qvalue_tdmodule,
)
from tensordict import TensorDictBase
from tensordict.nn import InteractionType, set_interaction_type
from torchrl.data import Bounded, LazyTensorStorage, TensorDictReplayBuffer
from torchrl.data.replay_buffers.samplers import RandomSampler
from torchrl.envs import EnvBase
from torchrl.envs.utils import step_mdp
from torchrl.objectives import SACLoss, SoftUpdate

from adaptive_slam.config_build import (
    NON_NEGATIVE,
    POSITIVE,
    UNIT,
    UNIT_OPEN_LOW,
    at_least,
    check_domains,
    domains,
    enum_value,
    in_range,
)
from adaptive_slam.errors import ConfigError

from .checkpoint import (
    FORMAT_VERSION,
    capture_rng_state,
    dump_replay_buffer,
    load_replay_buffer,
    prune_checkpoints,
)
from .run_logger import RunLogger, env_last_info, step_row
from .sac_fast import PlainSacLoss
from .scaffold import TrainerScaffold
from .signals import StopOnSignal

__all__ = ["Learner", "Network", "OnlineSacTrainer", "SacConfig", "WarmStartAction"]

log = logging.getLogger(__name__)

#: What a transition keeps in the replay buffer (SACLoss reads nothing else).
TRANSITION_KEYS: tuple[Any, ...] = (
    "observation",
    "action",
    ("next", "observation"),
    ("next", "reward"),
    ("next", "done"),
    ("next", "terminated"),
)


#: The same for the shared-encoder networks: the token observations instead of the vector.
TOKEN_KEYS: tuple[str, ...] = ("imu", "imu_mask", "context")
TOKEN_TRANSITION_KEYS: tuple[Any, ...] = (
    *TOKEN_KEYS,
    "action",
    *(("next", k) for k in TOKEN_KEYS),
    ("next", "reward"),
    ("next", "done"),
    ("next", "terminated"),
)


class Learner(str, Enum):
    """Where SAC's gradient steps run (``SacConfig.learner``): after each scan in the acting
    thread (deterministic), or in a background thread (asynchronous, as deployed)."""

    inline = "inline"
    thread = "thread"


class WarmStartAction(str, Enum):
    """What acts during SAC's warm start (``SacConfig.warm_start_action``): the policy (the
    paper) or the zero action (the parameters stay put)."""

    policy = "policy"
    zero = "zero"


class Network(str, Enum):
    """SAC's networks (``SacConfig.network``): the paper's MLPs on the flat observation, or the
    shared temporal encoder on the IMU tokens and the context."""

    mlp = "mlp"
    shared_encoder = "shared_encoder"


#: What a gradient step reads from a sampled batch, in :class:`PlainSacLoss`'s argument order.
BATCH_KEYS: tuple[Any, ...] = (
    "observation",
    "action",
    ("next", "observation"),
    ("next", "reward"),
    ("next", "terminated"),
)

#: The statistics of one gradient step (``update`` returns their means).
_STATS = ("loss_actor", "loss_qvalue", "loss_alpha", "alpha", "entropy")


@domains(
    batch_size=at_least(1),
    buffer_size=at_least(1),
    actor_lr=POSITIVE,
    critic_lr=POSITIVE,
    alpha_lr=POSITIVE,
    gamma=UNIT,
    tau=UNIT_OPEN_LOW,
    init_alpha=POSITIVE,
    hidden=at_least(1),
    utd_ratio=NON_NEGATIVE,
    publish_every=at_least(1),
    warm_start_steps=NON_NEGATIVE,
    learning_starts=at_least(1),
    random_steps=NON_NEGATIVE,
    checkpoint_every=NON_NEGATIVE,
    num_threads=in_range(-1024, 1024),
    d_model=at_least(1),
    n_heads=at_least(1),
)
@dataclass
class SacConfig:
    """Hyper-parameters of :class:`OnlineSacTrainer` (network sizes come from the env's specs).

    Learning rates, discount ``gamma``, Polyak ``tau`` and the initial temperature ``init_alpha``
    follow SAC's usual values; ``target_entropy`` is ``"auto"`` (−dim A) or a number (a numeric
    string is accepted, for command lines). ``utd_ratio``: gradient steps per scan (the paper's
    100 Hz updates vs 10 Hz scans → 10); ``learner``: ``"inline"`` (deterministic) or ``"thread"``
    (asynchronous, see the module docstring), ``publish_every``: the thread learner's gradient
    steps between weight copies to the acting actor. ``warm_start_steps`` scans of warm start
    first (the policy acts, or zeros with ``warm_start_action="zero"``), then ``random_steps``
    uniformly random actions, then the policy; ``learning_starts``: stored transitions before the
    first gradient step (see the module docstring). ``deterministic_eval``: act
    with the policy's deterministic action (the squashed mean) during :meth:`OnlineSacTrainer.run`
    too — a deployment that still learns but does not explore; :meth:`OnlineSacTrainer.evaluate`
    is always deterministic. ``checkpoint_every`` scans (0: only at the end of ``run``; needs a
    ``checkpoint_dir``). ``num_threads``: ``torch.set_num_threads`` (process-wide; ≤ 0 leaves it),
    one by default so that runs are reproducible and leave cores to the SLAM. ``loss_function``:
    the critic's regression loss (``"l2"`` as in SAC; TorchRL's default is ``"smooth_l1"``).
    ``network``: :class:`Network` (the module docstring); ``d_model`` / ``n_heads`` size the
    shared encoder (``"shared_encoder"`` only).
    """

    batch_size: int = 256
    buffer_size: int = 100_000
    actor_lr: float = 3e-4
    critic_lr: float = 3e-4
    alpha_lr: float = 3e-4
    gamma: float = 0.99
    tau: float = 0.005
    init_alpha: float = 1.0
    target_entropy: float | str = "auto"
    hidden: tuple[int, ...] = (256, 256)
    utd_ratio: float = 10.0
    learner: Learner | str = Learner.inline
    publish_every: int = 1
    warm_start_steps: int = 50
    warm_start_action: WarmStartAction | str = WarmStartAction.policy
    learning_starts: int = 10
    random_steps: int = 0
    deterministic_eval: bool = False
    seed: int = 0
    device: str = "cpu"
    checkpoint_every: int = 0
    num_threads: int = 1
    loss_function: str = "l2"
    network: Network | str = Network.mlp
    d_model: int = 64
    n_heads: int = 4

    def __post_init__(self) -> None:
        self.learner = enum_value(Learner, self.learner, "sac.learner")
        self.warm_start_action = enum_value(
            WarmStartAction, self.warm_start_action, "sac.warm_start_action"
        )
        self.network = enum_value(Network, self.network, "sac.network")
        self.hidden = tuple(int(h) for h in self.hidden)
        check_domains(self, "sac")
        if self.d_model % self.n_heads:
            raise ConfigError(
                f"sac.d_model ({self.d_model}) must be divisible by sac.n_heads ({self.n_heads})"
            )

    def target_entropy_value(self) -> float | str:
        """``"auto"`` or the target entropy as a float."""
        if isinstance(self.target_entropy, str) and self.target_entropy != "auto":
            try:
                return float(self.target_entropy)
            except ValueError:
                raise ConfigError(
                    f"sac.target_entropy must be 'auto' or a number, got {self.target_entropy!r}"
                ) from None
        return self.target_entropy


def _action_spec(env: EnvBase) -> Bounded:
    spec = env.action_spec
    if not isinstance(spec, Bounded):
        raise ConfigError(
            f"OnlineSacTrainer needs a Bounded 'action' spec, got {type(spec).__name__}"
        )
    return spec


class OnlineSacTrainer(TrainerScaffold):
    """Online SAC on any env with an ``"observation"`` vector and a ``Bounded`` ``"action"``.

    Networks: ``SacActor`` (``TanhNormal`` inside the action bounds) and two independently
    initialised ``QCritic``s given to ``SACLoss`` as a list (clipped double-Q, target copies of
    both, updated by ``SoftUpdate`` after every gradient step), all spectrally normalised; a
    gradient step computes that loss with :class:`~.sac_fast.PlainSacLoss` (the same math on the
    same tensors without the tensordict/vmap overhead) and fused Adam steps. The
    trained actor shares its parameters with the loss; the *acting* actor is a separate copy in
    eval mode (so acting never advances the spectral-norm power iteration) that receives the
    weights after each scan's updates (inline) or every ``publish_every`` steps (thread).
    ``collect`` / ``update`` / ``evaluate`` are the loop's three phases and :meth:`run` chains them;
    :meth:`save_checkpoint` / :meth:`load` make a run resumable (:class:`~.scaffold.
    TrainerScaffold`). Constructing a trainer seeds torch's global RNG and the env
    (``config.seed``) and sets torch's thread count.
    """

    algorithm = "sac_online"
    counter = "total_steps"

    def __init__(
        self,
        env: EnvBase,
        config: SacConfig,
        logger: RunLogger | None = None,
        checkpoint_dir: Path | None = None,
        keep_checkpoints: int | None = None,
    ) -> None:
        self.env = env
        self.config = config
        self.keep_checkpoints = keep_checkpoints  # step_* dirs kept beside last (None: all)
        self._setup(config, logger, checkpoint_dir)
        env.set_seed(config.seed)

        spec = _action_spec(env).to(self.device)
        self.action_spec = spec
        self.tokens = config.network == Network.shared_encoder.value
        self.transition_keys = TOKEN_TRANSITION_KEYS if self.tokens else TRANSITION_KEYS
        act_dim = int(spec.shape[-1])
        if self.tokens:
            keys = set(env.observation_spec.keys())
            missing = [k for k in TOKEN_KEYS if k not in keys]
            if missing:
                raise ConfigError(
                    f"SAC with network=shared_encoder needs observations {missing} in the env's "
                    f"spec (an IMU window: env=race)"
                )
            self.imu_dim = int(env.observation_spec["imu"].shape[-1])
            obs_dim = int(env.observation_spec["context"].shape[-1])
        else:
            obs_dim = int(env.observation_spec["observation"].shape[-1])
        self.obs_dim, self.act_dim = obs_dim, act_dim
        self.actor = self._make_actor(spec).to(self.device)
        qnets = [self._make_critic().to(self.device) for _ in range(2)]
        self.loss = SACLoss(
            self.actor,
            qnets,
            num_qvalue_nets=2,
            loss_function=config.loss_function,
            alpha_init=config.init_alpha,
            action_spec=spec,
            target_entropy=config.target_entropy_value(),
            **({"deactivate_vmap": True} if self.tokens else {}),
        )
        self.loss.make_value_estimator(gamma=config.gamma)
        self.loss.to(self.device)
        self.target_updater = SoftUpdate(self.loss, tau=config.tau)
        # SACLoss's math on SACLoss's own tensors, in plain torch (sac_fast.py): what a gradient
        # step runs (SACLoss keeps the parameters, targets and state dict; tests compare the two)
        self.plain_loss = (
            None
            if self.tokens
            else PlainSacLoss(self.loss, self.target_updater, spec.space.low, spec.space.high)
        )
        # The acting actor lives on the env's device (the CPU: with device=cuda the learner runs
        # on the GPU and its weights are published to this CPU copy, as in the paper). A fresh
        # module with its own TanhNormal bounds (``.to`` does not move those), built without
        # touching the global RNG and given the trained actor's state.
        self.acting_device = torch.device(env.device if env.device is not None else "cpu")
        self.acting_spec = _action_spec(env).to(self.acting_device)
        with torch.random.fork_rng(devices=[]):
            acting = self._make_actor(self.acting_spec)
        acting.load_state_dict(self.actor.state_dict())
        self.acting_actor = acting.to(self.acting_device).eval()
        self.acting_actor.requires_grad_(False)
        trained = self.actor.state_dict(keep_vars=True)  # the loss's own tensors (shared)
        self._publish_pairs = [
            (tensor, trained[name])
            for name, tensor in self.acting_actor.state_dict(keep_vars=True).items()
        ]

        # fused Adam (one kernel per optimiser, CPU and CUDA): a third of the foreach step time
        self.actor_optim = torch.optim.Adam(
            self.loss.actor_network_params.parameters(), lr=config.actor_lr, fused=True
        )
        self.critic_optim = torch.optim.Adam(
            self.loss.qvalue_network_params.parameters(), lr=config.critic_lr, fused=True
        )
        self.alpha_optim = torch.optim.Adam([self.loss.log_alpha], lr=config.alpha_lr, fused=True)

        generator = torch.Generator().manual_seed(config.seed)
        self.rb = TensorDictReplayBuffer(
            storage=LazyTensorStorage(config.buffer_size),
            sampler=RandomSampler(),
            batch_size=config.batch_size,
            generator=generator,
        )

        # Counters (all saved in checkpoints).
        self.total_steps = 0  # env steps (= scans) taken by the acting policy
        self.grad_steps = 0
        self.episodes = 0  # completed episodes
        self.episode_steps = 0
        self.episode_return = 0.0
        self._credit = 0.0  # fractional gradient-step credit of the inline learner
        self.learner_time_s = 0.0  # time inside gradient steps (for grad steps / s)
        self.publishes = 0
        self._td: TensorDictBase | None = None  # current observation; None: reset first
        # the current episode's actions and the env's parameter values at its reset: a resumed
        # trainer replays them on a fresh episode of the same seed to reach the same env state
        self._episode_actions: list[torch.Tensor] = []
        self._episode_start_env: dict[str, Any] = {}
        self._resume_actions: list[torch.Tensor] = []

        # Thread learner state. _learn_lock is held for a whole gradient step (checkpoints take
        # it to see a consistent state); _buffer_lock guards the replay buffer; _acting_lock the
        # acting actor's weights; _stats_lock the learner's reports to the main thread.
        self._learn_lock = threading.RLock()
        self._buffer_lock = threading.Lock()
        self._acting_lock = threading.Lock()
        self._stats_lock = threading.Lock()
        self._pending_stats: list[dict[str, float]] = []
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._learner_error: BaseException | None = None

    def _encoder(self) -> SharedTemporalEncoder:
        cfg = self.config
        return SharedTemporalEncoder(self.imu_dim, self.obs_dim, cfg.d_model, cfg.n_heads)

    def _make_actor(self, spec: Bounded) -> Any:
        """The actor (``TanhNormal`` inside ``spec``) of the configured :class:`Network`."""
        hidden = tuple(self.config.hidden)
        if not self.tokens:
            return sac_actor_tdmodule(SacActor(self.obs_dim, self.act_dim, hidden), spec)
        encoder = self._encoder()
        head = SacActor(encoder.policy_readout.out_features, self.act_dim, hidden)
        return sac_encoder_actor_tdmodule(encoder, head, spec)

    def _make_critic(self) -> Any:
        """One Q-network of the configured :class:`Network`."""
        hidden = tuple(self.config.hidden)
        if not self.tokens:
            return sac_qvalue_tdmodule(QCritic(self.obs_dim, self.act_dim, hidden))
        encoder = self._encoder()
        critic = QCritic(encoder.policy_readout.out_features, self.act_dim, hidden)
        return sac_encoder_qvalue_tdmodule(encoder, critic)

    # --- acting ----------------------------------------------------------------------------------
    @property
    def phase(self) -> str:
        """``"warm_start"``, ``"random"`` or ``"policy"`` for the next scan."""
        cfg = self.config
        if self.total_steps < cfg.warm_start_steps:
            return "warm_start"
        if self.total_steps < cfg.warm_start_steps + cfg.random_steps:
            return "random"
        return "policy"

    def policy(self, td: TensorDictBase, deterministic: bool = False) -> TensorDictBase:
        """The acting actor on ``td`` (writes ``"loc"``, ``"scale"``, ``"action"``): a sample
        from the ``TanhNormal`` (torch's global RNG), or its deterministic action."""
        mode = InteractionType.DETERMINISTIC if deterministic else InteractionType.RANDOM
        with torch.no_grad(), set_interaction_type(mode), self._acting_lock:
            return self.acting_actor(td.to(self.acting_device))

    def act(self, td: TensorDictBase) -> TensorDictBase:
        """Write the next scan's ``"action"`` into ``td`` following the schedule (:attr:`phase`):
        the policy (or zeros) during the warm start, uniform-random actions, then the policy."""
        phase = self.phase
        if phase == "warm_start" and self.config.warm_start_action == "zero":
            td.set("action", self.acting_spec.zero())
            return td
        if phase == "random":
            td.set("action", self.acting_spec.rand())
            return td
        return self.policy(td, deterministic=self.config.deterministic_eval)

    def _publish(self) -> None:
        """Copy the trained actor's weights (and spectral-norm vectors) to the acting copy
        (tensor by tensor, across devices where the learner is on a GPU)."""
        with torch.no_grad(), self._acting_lock:
            for acting, trained in self._publish_pairs:
                acting.copy_(trained)
        self.publishes += 1

    # --- collect ---------------------------------------------------------------------------------
    def _reset(self) -> TensorDictBase:
        self.episode_steps = 0
        self.episode_return = 0.0
        self._episode_actions = []
        self._episode_start_env = self._env_state()
        return self.env.reset()

    def collect(self, n_steps: int = 1) -> int:
        """Take ``n_steps`` env steps with the acting policy, storing each transition and logging
        it; an episode end is logged and the env reset before the next step. Returns the number of
        episodes finished."""
        finished = 0
        for _ in range(n_steps):
            if self._td is None:
                self._td = self._reset()
            phase = self.phase
            td = self.env.step(self.act(self._td))
            self._episode_actions.append(td["action"].detach().to("cpu").clone())
            transition = td.select(*self.transition_keys).to("cpu")
            with self._buffer_lock:
                self.rb.add(transition)
            self.total_steps += 1
            self.episode_steps += 1
            reward = float(td["next", "reward"].sum())
            self.episode_return += reward
            if self.logger is not None:
                self.logger.log_step(
                    step_row(
                        env_last_info(self.env),
                        step=self.total_steps,
                        episode=self.episodes,
                        episode_step=self.episode_steps,
                        reward=reward,
                        action=td["action"],
                        phase=phase,
                        grad_steps=self.grad_steps,
                    )
                )
            if bool(td["next", "done"].any()):
                if self.logger is not None:
                    self.logger.log_episode(
                        {"episode": self.episodes, "end_step": self.total_steps}
                    )
                self.episodes += 1
                finished += 1
                self._td = None
            else:
                self._td = step_mdp(td, keep_other=False)
        return finished

    # --- update ----------------------------------------------------------------------------------
    def can_update(self) -> bool:
        """``learning_starts`` transitions stored (and, with a zero-action warm start, past
        it): batches are sampled with replacement, so fewer than ``batch_size`` suffice."""
        cfg = self.config
        if cfg.warm_start_action == "zero" and self.total_steps < cfg.warm_start_steps:
            return False
        return len(self.rb) >= cfg.learning_starts

    def _sample_batch(self) -> list[torch.Tensor]:
        """``self.rb.sample()`` reduced to the five tensors the loss reads (:data:`BATCH_KEYS`):
        the buffer's sampler draws the indices (the same generator, so the same batches) and
        they are gathered from the storage directly, without building a tensordict."""
        rb = self.rb
        index, _ = rb._sampler.sample(rb._storage, self.config.batch_size)
        data = rb._storage._storage
        return [data.get(key).index_select(0, index) for key in BATCH_KEYS]

    def _grad_step(self) -> dict[str, float]:
        t0 = time.perf_counter()
        if self.plain_loss is None:  # the shared encoder: TorchRL's SACLoss on the tensordict
            with self._buffer_lock:
                sampled = self.rb.sample().to(self.device)
            losses = self.loss(sampled)
            out: Any = SimpleNamespace(**{k: losses.get(k) for k in _STATS})
        else:
            with self._buffer_lock:
                batch = self._sample_batch()
            # SACLoss's math on SACLoss's tensors, without its tensordict and vmap overhead
            out = self.plain_loss(*(t.to(self.device) for t in batch))
        total = out.loss_actor + out.loss_qvalue + out.loss_alpha
        # One backward for the three losses: the critic is detached inside the actor loss and
        # the log-prob inside the temperature loss, so each gradient reaches only its own
        # optimiser's parameters (the usual TorchRL SAC recipe, one optimiser per learning rate).
        for optim in (self.actor_optim, self.critic_optim, self.alpha_optim):
            optim.zero_grad(set_to_none=True)
        total.backward()
        for optim in (self.actor_optim, self.critic_optim, self.alpha_optim):
            optim.step()
        if self.plain_loss is None:
            self.target_updater.step()
        else:
            self.plain_loss.polyak()  # = self.target_updater.step()
        values = torch.stack([getattr(out, key) for key in _STATS]).detach().tolist()  # one sync
        self.grad_steps += 1
        self.learner_time_s += time.perf_counter() - t0
        return dict(zip(_STATS, values, strict=True))

    def update(self, n_grad_steps: int) -> dict[str, float]:
        """``n_grad_steps`` gradient steps (batch sample, SAC loss, actor / critic / temperature
        optimiser steps, Polyak target update each), then publish the weights to the acting actor.
        Returns the mean of each loss statistic (empty when no step ran)."""
        if n_grad_steps <= 0:
            return {}
        with self._learn_lock:
            reports = [self._grad_step() for _ in range(n_grad_steps)]
            self._publish()
        return _mean_reports(reports)

    def _update_row(self, stats: dict[str, float], n: int) -> dict[str, Any]:
        rate = self.grad_steps / self.learner_time_s if self.learner_time_s > 0 else math.nan
        return {
            "step": self.total_steps,
            "grad_steps": self.grad_steps,
            "n_grad_steps": n,
            "publishes": self.publishes,
            "grad_steps_per_s": rate,
            **stats,
        }

    # --- thread learner ---------------------------------------------------------------------------
    def _learner_loop(self) -> None:
        try:
            every = self.config.publish_every
            while not self._stop.is_set():
                if not self.can_update():
                    self._stop.wait(1e-3)
                    continue
                with self._learn_lock:
                    stats = self._grad_step()
                    if self.grad_steps % every == 0:
                        self._publish()
                with self._stats_lock:
                    self._pending_stats.append(stats)
        except BaseException as exc:  # surfaced in the main thread by _check_learner
            self._learner_error = exc

    def start_learner(self) -> None:
        """Start the background learner thread (``learner="thread"``); idempotent."""
        if self._thread is not None and self._thread.is_alive():
            return
        self._stop.clear()
        self._thread = threading.Thread(target=self._learner_loop, name="sac-learner", daemon=True)
        self._thread.start()

    def stop_learner(self) -> None:
        """Stop and join the learner thread, then publish its latest weights."""
        if self._thread is None:
            return
        self._stop.set()
        self._thread.join()
        self._thread = None
        self._publish()
        self._check_learner()

    def _check_learner(self) -> None:
        if self._learner_error is not None:
            err, self._learner_error = self._learner_error, None
            raise RuntimeError("the SAC learner thread failed") from err

    def _drain_stats(self) -> tuple[dict[str, float], int]:
        with self._stats_lock:
            reports, self._pending_stats = self._pending_stats, []
        return _mean_reports(reports), len(reports)

    # --- loop ------------------------------------------------------------------------------------
    def run(
        self,
        total_steps: int,
        on_step: Callable[[int], None] | None = None,
        max_episodes: int = 0,
    ) -> dict[str, Any]:
        """Run until :attr:`total_steps` reaches ``total_steps`` (a global count, so a resumed
        trainer continues where its checkpoint stopped) or, when ``max_episodes`` > 0, until
        :attr:`episodes` reaches it (also global): per scan, collect one step, then the
        inline learner's ``utd_ratio`` gradient steps on average (or let the thread learner run),
        checkpoint every ``checkpoint_every`` scans and once at the end. ``on_step(total_steps)``
        is called after each scan (for a progress bar). A SIGINT / SIGTERM ends the loop after
        the current scan, as if it were the last (:attr:`interrupted` holds its name, the summary
        ``"interrupted": true`` and ``"signal"``). Periodic checkpoints beyond the
        ``keep_checkpoints`` newest are deleted. Closes the logger with the summary, which is
        returned."""
        return self.run_loop(total_steps, on_step, max_episodes)

    def _run(
        self,
        stopper: StopOnSignal,
        total_steps: int,
        on_step: Callable[[int], None] | None = None,
        max_episodes: int = 0,
    ) -> dict[str, Any]:
        cfg = self.config
        t0 = time.perf_counter()
        steps0, grad0, learner0 = self.total_steps, self.grad_steps, self.learner_time_s
        threaded = cfg.learner == "thread"
        if threaded:
            self.start_learner()
        try:
            while (
                self.total_steps < total_steps
                and not (max_episodes > 0 and self.episodes >= max_episodes)
                and not stopper.stopped
            ):
                self._check_learner()
                self.collect(1)
                if threaded:
                    stats, n = self._drain_stats()
                    if n and self.logger is not None:
                        self.logger.log_update(self._update_row(stats, n))
                elif self.can_update():
                    self._credit += cfg.utd_ratio
                    n = int(self._credit)
                    self._credit -= n
                    stats = self.update(n)
                    if n and self.logger is not None:
                        self.logger.log_update(self._update_row(stats, n))
                if (
                    cfg.checkpoint_every
                    and self.checkpoint_dir is not None
                    and self.total_steps % cfg.checkpoint_every == 0
                ):
                    self.save_checkpoint(self.checkpoint_dir / f"step_{self.total_steps:07d}")
                    prune_checkpoints(self.checkpoint_dir, self.keep_checkpoints)
                if on_step is not None:
                    on_step(self.total_steps)
        finally:
            if threaded:
                self.stop_learner()
        self.interrupted = stopper.name
        if threaded and self.logger is not None:
            stats, n = self._drain_stats()
            if n:
                self.logger.log_update(self._update_row(stats, n))
        wall = time.perf_counter() - t0
        if self.checkpoint_dir is not None:
            self.save_checkpoint(self.checkpoint_dir / "last")
        learner_s = self.learner_time_s - learner0
        run_grad = self.grad_steps - grad0
        summary: dict[str, Any] = {
            "algorithm": "sac_online",
            "learner": cfg.learner,
            "total_steps": self.total_steps,
            "run_steps": self.total_steps - steps0,
            "grad_steps": self.grad_steps,
            "run_grad_steps": run_grad,
            "grad_steps_per_s": run_grad / learner_s if learner_s > 0 else math.nan,
            "grad_steps_per_wall_s": run_grad / wall if wall > 0 else math.nan,
            "env_steps_per_s": (self.total_steps - steps0) / wall if wall > 0 else math.nan,
            "publishes": self.publishes,
            "episodes_finished": self.episodes,
            "alpha": float(self.loss.log_alpha.detach().exp()),
            "run_wall_time_s": wall,
            "env_params": self._env_state().get("pipeline_params"),
        }
        return summary

    # --- evaluate --------------------------------------------------------------------------------
    def evaluate(
        self, n_steps: int, env: EnvBase | None = None, logger: RunLogger | None = None
    ) -> dict[str, Any]:
        """``n_steps`` steps with the acting actor's deterministic action, no storing, no
        learning, from a fresh episode of ``env`` (default: the training env, whose current
        episode is then abandoned: training resumes with a reset). Episode ends reset the env.
        Steps are logged to ``logger`` when given. Returns reward and position-error statistics.
        """
        target = self.env if env is None else env
        if env is None:
            self._td = None
        td = target.reset()
        rewards: list[float] = []
        errors: list[float] = []
        episodes = 0
        for i in range(n_steps):
            td = target.step(self.policy(td, deterministic=True))
            reward = float(td["next", "reward"].sum())
            rewards.append(reward)
            info = env_last_info(target)
            err = info.get("position_error_m")
            if err is not None and math.isfinite(float(err)):
                errors.append(float(err))
            if logger is not None:
                logger.log_step(
                    step_row(info, step=i + 1, episode=episodes, reward=reward, action=td["action"])
                )
            if bool(td["next", "done"].any()):
                if logger is not None:
                    logger.log_episode()
                episodes += 1
                td = target.reset()
            else:
                td = step_mdp(td, keep_other=False)
        return {
            "steps": n_steps,
            "episodes_finished": episodes,
            "mean_reward": float(np.mean(rewards)) if rewards else math.nan,
            "return": float(np.sum(rewards)),
            "mean_position_error_m": float(np.mean(errors)) if errors else math.nan,
            "max_position_error_m": float(np.max(errors)) if errors else math.nan,
        }

    # --- checkpoints -----------------------------------------------------------------------------
    def spec(self) -> dict[str, Any]:
        """What a checkpoint must share with the trainer that loads it: the algorithm, the env
        (class, pipeline, context, controlled parameters, observation and action sizes) and the
        network sizes."""
        base = getattr(self.env, "base_env", self.env)
        pipeline = getattr(base, "pipeline", None)
        param_specs = getattr(base, "param_specs", None)
        return {
            "algorithm": "sac_online",
            "env": type(base).__name__,
            "pipeline": None if pipeline is None else type(pipeline).__name__,
            "context": getattr(base, "context", None),
            "params": None if param_specs is None else [str(p.name) for p in param_specs],
            "observation_dim": self.obs_dim,
            "action_dim": self.act_dim,
            "hidden": list(self.config.hidden),
            "network": self.config.network,
            **(
                {"d_model": self.config.d_model, "n_heads": self.config.n_heads}
                if self.tokens
                else {}
            ),
        }

    def state_dict(self) -> dict[str, Any]:
        """Everything but the replay buffer: networks, targets, temperature, optimisers, counters,
        RNG states, the env's parameter values, the current episode's actions (to replay it on
        resume) and the logger's episode state, with the format version and :meth:`spec`."""
        return {
            "format": FORMAT_VERSION,
            "spec": self.spec(),
            "loss": self.loss.state_dict(),
            "acting_actor": self.acting_actor.state_dict(),
            "actor_optim": self.actor_optim.state_dict(),
            "critic_optim": self.critic_optim.state_dict(),
            "alpha_optim": self.alpha_optim.state_dict(),
            "counters": {
                "total_steps": self.total_steps,
                "grad_steps": self.grad_steps,
                "episodes": self.episodes,
                "episode_steps": self.episode_steps,
                "episode_return": self.episode_return,
                "credit": self._credit,
                "learner_time_s": self.learner_time_s,
                "publishes": self.publishes,
            },
            "rng": capture_rng_state(),
            "env": self._env_state(),
            "episode": {
                "start_env": self._episode_start_env,
                "actions": [a.clone() for a in self._episode_actions],
            },
            "logger": None if self.logger is None else self.logger.state(),
            "config": asdict(self.config),
            "last_observation": None if self._td is None else self._td.to("cpu").clone(),
        }

    def _checkpoint_lock(self) -> Any:
        # the learner is paused while saving, so the thread learner's state is consistent
        return self._learn_lock

    def _write_extra(self, directory: Path) -> dict[str, Any]:
        with self._buffer_lock:
            dump_replay_buffer(self.rb, directory)
            return {"transitions": len(self.rb)}

    def _meta(self) -> dict[str, Any]:
        return {
            "total_steps": self.total_steps,
            "grad_steps": self.grad_steps,
            "episodes": self.episodes,
            "env": self._env_state(),
        }

    def save_checkpoint(self, path: Path) -> Path:
        """Write a resumable checkpoint directory at ``path`` atomically (temp dir, then rename):
        ``state.pt`` (:meth:`state_dict`), ``replay_buffer/`` and ``meta.json``. The learner is
        paused (its lock held) while saving, so the thread learner's state is consistent; the
        logger's CSVs are flushed first, so they hold every row up to the checkpoint."""
        return super().save_checkpoint(path)

    @classmethod
    def load(
        cls,
        path: Path,
        env: EnvBase,
        config: SacConfig,
        logger: RunLogger | None = None,
        checkpoint_dir: Path | None = None,
        keep_checkpoints: int | None = None,
    ) -> OnlineSacTrainer:
        """Rebuild a trainer on ``env`` and restore a checkpoint: networks, targets, temperature,
        optimiser states, replay buffer (with its sampler's generator), counters, the env's
        parameter values and, last, the RNG states — so the next sampled action and the next
        update equal those the saved trainer would have produced. The env's SLAM state is rebuilt
        by replaying the current episode: a fresh episode of the same seed (``seed + episodes``)
        stepped with the checkpoint's actions of that episode (at most one episode of env steps;
        a warning if the replayed observation differs from the saved one, e.g. an env that is not
        deterministic). A ``logger`` writing into the checkpoint's own run dir continues its CSVs
        (:meth:`RunLogger.resume`). A checkpoint that is not one (:func:`read_checkpoint`) or was
        written for another env, algorithm or network sizes raises
        :class:`~adaptive_slam.errors.InputFormatError` naming ``path``, before anything is
        restored."""
        state = cls._read(path)
        trainer = cls(env, config, logger, checkpoint_dir, keep_checkpoints)
        return cls._from_checkpoint(path, state, trainer, logger)

    def _restore(self, path: Path, state: dict[str, Any]) -> None:
        self.loss.load_state_dict(state["loss"])
        self.acting_actor.load_state_dict(state["acting_actor"])
        self.actor_optim.load_state_dict(state["actor_optim"])
        self.critic_optim.load_state_dict(state["critic_optim"])
        self.alpha_optim.load_state_dict(state["alpha_optim"])
        counters = state["counters"]
        self.total_steps = int(counters["total_steps"])
        self.grad_steps = int(counters["grad_steps"])
        self.episodes = int(counters["episodes"])
        self._credit = float(counters["credit"])
        self.learner_time_s = float(counters["learner_time_s"])
        self.publishes = int(counters["publishes"])
        self._resume_actions = list(state["episode"]["actions"])

    def _resume_env(self, path: Path, state: dict[str, Any]) -> None:
        load_replay_buffer(self.rb, path)
        self.env.set_seed(self.config.seed + self.episodes)
        if self._resume_actions:
            episode = state["episode"]
            self._replay_episode(
                episode["start_env"], self._resume_actions, state.get("last_observation")
            )
            self.episode_return = float(state["counters"]["episode_return"])
        else:  # at an episode boundary: the next reset applies the carried parameter values
            self._restore_env_state(state.get("env", {}))
        self._resume_actions = []

    def _replay_episode(
        self,
        start_env: dict[str, Any],
        actions: list[torch.Tensor],
        saved: TensorDictBase | None,
    ) -> None:
        """Reset the env to the current episode's start and step it with ``actions`` (nothing
        stored or logged), leaving :attr:`_td` on the observation the saved trainer acted on."""
        log.info("resume: replaying %d steps of episode %d", len(actions), self.episodes)
        self._restore_env_state(start_env)
        td = self._reset()
        for action in actions:
            td.set("action", action.to(self.acting_device))
            td = self.env.step(td)
            self._episode_actions.append(action.clone())
            if bool(td["next", "done"].any()):
                log.warning(
                    "resume: the env ended episode %d while replaying it (the env is not "
                    "deterministic?): the run goes on with a new episode",
                    self.episodes,
                )
                self._td = None
                return
            td = step_mdp(td, keep_other=False)
        self.episode_steps = len(actions)
        key = "context" if self.tokens else "observation"
        if saved is not None and not torch.equal(td[key].to("cpu"), saved[key].to("cpu")):
            log.warning(
                "resume: the replayed episode's observation differs from the checkpoint's "
                "(the env is not deterministic?): continuing from the replayed state"
            )
        self._td = td


def _mean_reports(reports: list[dict[str, float]]) -> dict[str, float]:
    if not reports:
        return {}
    return {key: float(np.mean([r[key] for r in reports])) for key in reports[0]}
