"""Benchmark: ``OnlineSacTrainer.update`` against the plain-torch floor, in one run.

Times, in the same process and interleaved (floor block, trainer block, floor block, …, so that
whatever else loads the machine weighs on both alike):

* the floor: ``benchmarks/sac_floor.py``'s minimal plain-torch SAC step (2 × 256 actor and twin
  critics with targets, no spectral norm, no temperature, no TorchRL);
* the trainer: ``OnlineSacTrainer.update(--utd)`` (the inline learner's per-scan call: ``--utd``
  gradient steps, then one publish to the acting actor) with the same batch size (256), the
  same network sizes (observation 22, action 8 — the race env's — and 2 × 256 hidden units) and
  one torch thread, on a replay buffer of random transitions.

Prints the steps/s of each block, the median of each and the ratio trainer / floor (the median
of the per-repeat ratios). ``--ladder`` also times, in the same interleaving, the learner as it was
before issue 15 E and one change at a time (each its own trainer of the same seed):

* ``torchrl``: TorchRL's ``SACLoss`` forward, foreach Adam, ``rb.sample()``, ``SoftUpdate``,
  ``load_state_dict`` publish (the step before the change);
* ``torchrl+fused``: the same with fused Adam;
* ``plain-foreach``: today's step but foreach Adam;
* ``plain-rbsample``: today's step but batches from ``rb.sample()``.

Usage::

    python benchmarks/sac_speed.py [--repeats 30] [--steps 10] [--utd 10] [--device cpu]
        [--ladder]
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable

import torch
from adaptive_slam.trainers import OnlineSacTrainer, SacConfig
from adaptive_slam.trainers.sac_online import BATCH_KEYS
from sac_floor import ACT, BATCH, OBS, floor_step
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Composite, Unbounded
from torchrl.envs import EnvBase


class RandomVectorEnv(EnvBase):
    """Observation (22,), action in [-1, 1]^8, random next observation and reward."""

    def __init__(self) -> None:
        super().__init__(device="cpu")
        self.observation_spec = Composite(observation=Unbounded(shape=(OBS,)))
        self.action_spec = Bounded(low=-1.0, high=1.0, shape=(ACT,))
        self.reward_spec = Unbounded(shape=(1,))

    def _reset(self, tensordict: TensorDictBase | None = None) -> TensorDictBase:
        return TensorDict({"observation": torch.randn(OBS)}, [])

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        return TensorDict(
            {
                "observation": torch.randn(OBS),
                "reward": torch.randn(1),
                "done": torch.zeros(1, dtype=torch.bool),
                "terminated": torch.zeros(1, dtype=torch.bool),
            },
            [],
        )

    def _set_seed(self, seed: int | None) -> None:
        torch.manual_seed(0 if seed is None else seed)


def make_trainer(device: str, transitions: int = 4 * BATCH) -> OnlineSacTrainer:
    """A trainer on :class:`RandomVectorEnv` whose buffer holds ``transitions`` random ones."""
    config = SacConfig(batch_size=BATCH, warm_start_steps=0, num_threads=1, device=device)
    trainer = OnlineSacTrainer(RandomVectorEnv(), config)
    n = transitions
    trainer.rb.extend(
        TensorDict(
            {
                "observation": torch.randn(n, OBS),
                "action": torch.rand(n, ACT) * 2 - 1,
                "next": {
                    "observation": torch.randn(n, OBS),
                    "reward": torch.randn(n, 1),
                    "done": torch.zeros(n, 1, dtype=torch.bool),
                    "terminated": torch.zeros(n, 1, dtype=torch.bool),
                },
            },
            [n],
        )
    )
    return trainer


STAT_KEYS = ("loss_actor", "loss_qvalue", "loss_alpha", "alpha", "entropy")


def _foreach_adam(trainer: OnlineSacTrainer) -> None:
    cfg = trainer.config
    trainer.actor_optim = torch.optim.Adam(
        trainer.loss.actor_network_params.parameters(), lr=cfg.actor_lr
    )
    trainer.critic_optim = torch.optim.Adam(
        trainer.loss.qvalue_network_params.parameters(), lr=cfg.critic_lr
    )
    trainer.alpha_optim = torch.optim.Adam([trainer.loss.log_alpha], lr=cfg.alpha_lr)


def torchrl_update(trainer: OnlineSacTrainer, n: int) -> None:
    """``OnlineSacTrainer.update(n)`` as it was before issue 15 E (TorchRL's loss and updater)."""
    for _ in range(n):
        batch = trainer.rb.sample().to(trainer.device)
        out = trainer.loss(batch)
        total = out["loss_actor"] + out["loss_qvalue"] + out["loss_alpha"]
        optims = (trainer.actor_optim, trainer.critic_optim, trainer.alpha_optim)
        for optim in optims:
            optim.zero_grad(set_to_none=True)
        total.backward()
        for optim in optims:
            optim.step()
        trainer.target_updater.step()
        stats = {k: float(out[k].detach()) for k in STAT_KEYS}  # as the old step reported them
        assert len(stats) == len(STAT_KEYS)
    with torch.no_grad():
        trainer.acting_actor.load_state_dict(trainer.actor.state_dict())


def ladder(device: str) -> dict[str, Callable[[int], object]]:
    """The learner before the change and with one change at a time (see the module docstring)."""
    old = make_trainer(device)
    _foreach_adam(old)
    old_fused = make_trainer(device)
    plain_foreach = make_trainer(device)
    _foreach_adam(plain_foreach)
    plain_rb = make_trainer(device)
    rb = plain_rb.rb
    plain_rb._sample_batch = lambda: [rb.sample().get(k) for k in BATCH_KEYS]  # type: ignore[method-assign]
    return {
        "torchrl": lambda n: torchrl_update(old, n),
        "torchrl+fused": lambda n: torchrl_update(old_fused, n),
        "plain-foreach": plain_foreach.update,
        "plain-rbsample": plain_rb.update,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--repeats", type=int, default=30)
    parser.add_argument("--steps", type=int, default=10, help="gradient steps per block")
    parser.add_argument("--utd", type=int, default=10, help="gradient steps per update() call")
    parser.add_argument("--device", default="cpu", help="the trainer's learner device")
    parser.add_argument("--ladder", action="store_true", help="also time the older variants")
    args = parser.parse_args()
    torch.set_num_threads(1)
    floor = floor_step()
    trainer = make_trainer(args.device)
    learners: dict[str, Callable[[int], object]] = {"trainer": trainer.update}
    if args.ladder:
        learners.update(ladder(args.device))
    calls = max(1, args.steps // args.utd)
    steps = calls * args.utd
    sync = torch.cuda.synchronize if args.device.startswith("cuda") else (lambda: None)

    def floor_block() -> float:
        t0 = time.perf_counter()
        for _ in range(steps):
            floor()
        return steps / (time.perf_counter() - t0)

    def learner_block(update: Callable[[int], object]) -> float:
        sync()
        t0 = time.perf_counter()
        for _ in range(calls):
            update(args.utd)
        sync()
        return steps / (time.perf_counter() - t0)

    for _ in range(2):  # warm-up: allocator, first-call overheads
        floor()
        for update in learners.values():
            update(args.utd)
    floors: list[float] = []
    rates: dict[str, list[float]] = {name: [] for name in learners}
    for r in range(args.repeats):
        floors.append(floor_block())
        row = [f"repeat {r}: floor {floors[-1]:6.1f}"]
        for name, update in learners.items():
            rates[name].append(learner_block(update))
            row.append(f"{name} {rates[name][-1]:6.1f}")
        print(", ".join(row) + " steps/s")
    print(
        f"batch {BATCH}, obs {OBS}, act {ACT}, 2 x 256, torch threads {torch.get_num_threads()}, "
        f"trainer device {args.device}, update({args.utd}), {args.repeats} x {steps} steps each"
    )
    print(f"median: floor {statistics.median(floors):.1f} steps/s")
    for name, values in rates.items():
        ratio = statistics.median(b / a for a, b in zip(floors, values, strict=True))
        print(
            f"median: {name} {statistics.median(values):.1f} steps/s, "
            f"ratio {name}/floor {ratio:.2f}"
        )


if __name__ == "__main__":
    main()
