"""Benchmark: online SAC gradient steps per second at batch 256, alone and beside the running SLAM.

Figures (ParamAdaptEnv on Slam2D over the simulated hallway, all five parameters, the paper's
2 × 256 spectrally normalised actor and critics):

* (a) the learner alone: ``OnlineSacTrainer.update`` on a buffer filled with real transitions,
  nothing else running (the target is >= 100 grad steps/s, the racing paper's 100 Hz updates);
* the env alone: steps/s of the pipeline with the acting policy and no learning;
* (b) the thread learner while the env steps on the main thread: grad steps/s and env steps/s
  together (what a deployment sees: both share the CPU and Python's GIL);
* the inline learner at ``--utd`` grad steps per scan: env steps/s and grad steps/s of the loop.

Usage::

    python benchmarks/sac_throughput.py [--grad-steps 300] [--scans 300] [--threads 1]
        [--device cpu] [--utd 10]
"""

from __future__ import annotations

import argparse
import time

import torch
from adaptive_slam.trainers import OnlineSacTrainer, SacConfig

from adaptive_slam.envs import ParamAdaptEnv, RewardConfig, SimulatedHallwaySource
from adaptive_slam.slam2d.slam import Slam2D

# ms per unit of Slam2D's compute_cost, as benchmarks/env_steps.py (only rewards depend on it)
COST_TO_MS_2D = 6.5e-4
BATCH = 256


def _env(scans: int) -> ParamAdaptEnv:
    source = SimulatedHallwaySource(seed=0, max_scans=scans)
    return ParamAdaptEnv(
        lambda _: Slam2D(), source, RewardConfig(n_low=50, cost_to_ms=COST_TO_MS_2D)
    )


def _trainer(args: argparse.Namespace, learner: str) -> OnlineSacTrainer:
    config = SacConfig(
        batch_size=BATCH,
        warm_start_steps=0,
        learner=learner,  # type: ignore[arg-type]
        utd_ratio=args.utd,
        num_threads=args.threads,
        device=args.device,
    )
    trainer = OnlineSacTrainer(_env(args.scans + BATCH + 1), config)
    trainer.collect(BATCH)  # one batch of real transitions; the warm start is over
    return trainer


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--grad-steps", type=int, default=300)
    parser.add_argument("--scans", type=int, default=300, help="env steps of the (b) runs")
    parser.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--utd", type=float, default=10.0)
    args = parser.parse_args()

    # (a) the learner alone
    trainer = _trainer(args, "inline")
    trainer.update(20)  # warm-up: allocator, first-call overheads
    t0 = time.perf_counter()
    trainer.update(args.grad_steps)
    alone = args.grad_steps / (time.perf_counter() - t0)

    # the env alone, acting with the policy, no learning
    t0 = time.perf_counter()
    trainer.collect(args.scans)
    env_alone = args.scans / (time.perf_counter() - t0)

    # (b) the thread learner beside the env
    trainer = _trainer(args, "thread")
    grad0 = trainer.grad_steps
    t0 = time.perf_counter()
    trainer.start_learner()
    trainer.collect(args.scans)
    trainer.stop_learner()
    wall = time.perf_counter() - t0
    thread_grad = (trainer.grad_steps - grad0) / wall
    thread_env = args.scans / wall

    # the inline learner: utd grad steps per scan, on the one thread
    trainer = _trainer(args, "inline")
    steps0, grad0 = trainer.total_steps, trainer.grad_steps
    t0 = time.perf_counter()
    trainer.run(steps0 + args.scans)
    wall = time.perf_counter() - t0
    inline_env = (trainer.total_steps - steps0) / wall
    inline_grad = (trainer.grad_steps - grad0) / wall

    print(
        f"SAC batch {BATCH}, hidden 2x256, device {args.device}, torch threads "
        f"{torch.get_num_threads()}"
    )
    print(f"(a) learner alone:            {alone:7.1f} grad steps/s")
    print(f"    env alone (policy acting): {env_alone:7.1f} env steps/s")
    print(
        f"(b) thread learner + env:     {thread_grad:7.1f} grad steps/s, "
        f"{thread_env:6.1f} env steps/s"
    )
    print(
        f"    inline learner, utd {args.utd:g}:  {inline_grad:7.1f} grad steps/s, "
        f"{inline_env:6.1f} env steps/s"
    )


if __name__ == "__main__":
    main()
