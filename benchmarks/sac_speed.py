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
of the per-repeat ratios). Usage::

    python benchmarks/sac_speed.py [--repeats 30] [--steps 10] [--utd 10] [--device cpu]
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch
from adaptive_slam.trainers import OnlineSacTrainer, SacConfig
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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--repeats", type=int, default=30)
    parser.add_argument("--steps", type=int, default=10, help="gradient steps per block")
    parser.add_argument("--utd", type=int, default=10, help="gradient steps per update() call")
    parser.add_argument("--device", default="cpu", help="the trainer's learner device")
    args = parser.parse_args()
    torch.set_num_threads(1)
    floor = floor_step()
    trainer = make_trainer(args.device)
    calls = max(1, args.steps // args.utd)
    steps = calls * args.utd
    sync = torch.cuda.synchronize if args.device.startswith("cuda") else (lambda: None)

    def floor_block() -> float:
        t0 = time.perf_counter()
        for _ in range(steps):
            floor()
        return steps / (time.perf_counter() - t0)

    def trainer_block() -> float:
        sync()
        t0 = time.perf_counter()
        for _ in range(calls):
            trainer.update(args.utd)
        sync()
        return steps / (time.perf_counter() - t0)

    for _ in range(2):  # warm-up: allocator, first-call overheads
        floor()
        trainer.update(args.utd)
    floors, trainers = [], []
    for r in range(args.repeats):
        a, b = floor_block(), trainer_block()
        floors.append(a)
        trainers.append(b)
        print(f"repeat {r}: floor {a:6.1f} steps/s, trainer {b:6.1f} steps/s, ratio {b / a:.2f}")
    ratio = statistics.median(b / a for a, b in zip(floors, trainers, strict=True))
    print(
        f"batch {BATCH}, obs {OBS}, act {ACT}, 2 x 256, torch threads {torch.get_num_threads()}, "
        f"trainer device {args.device}, update({args.utd})"
    )
    print(
        f"median: floor {statistics.median(floors):.1f} steps/s, trainer "
        f"{statistics.median(trainers):.1f} steps/s, ratio trainer/floor {ratio:.2f}"
    )


if __name__ == "__main__":
    main()
