"""Benchmark: the compute floor of one SAC gradient step at batch 256 on this CPU.

A minimal SAC update in plain torch — 2 × 256 actor and twin critics with targets, one
backward, one Adam step, Polyak update; no spectral normalisation, no temperature, no TorchRL —
to separate what the networks cost from what ``OnlineSacTrainer`` (TorchRL ``SACLoss``, vmapped
critics, spectral norm) adds. One thread. Usage::

    python benchmarks/sac_floor.py [--steps 200]

``benchmarks/sac_speed.py`` times this floor and ``OnlineSacTrainer.update`` in one run.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import torch
from torch import nn

BATCH, OBS, ACT = 256, 22, 8  # the race env's observation and action sizes


def mlp(n_in: int, n_out: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Linear(n_in, 256), nn.ReLU(), nn.Linear(256, 256), nn.ReLU(), nn.Linear(256, n_out)
    )


def sample(actor: nn.Module, obs: torch.Tensor) -> torch.Tensor:
    mu, log_std = actor(obs).chunk(2, -1)
    return torch.tanh(mu + log_std.clamp(-5, 2).exp() * torch.randn_like(mu))


def floor_step(seed: int = 0) -> Callable[[], None]:
    """One plain-torch SAC gradient step on a fixed random batch (the floor), as a closure."""
    torch.manual_seed(seed)
    actor, q1, q2 = mlp(OBS, 2 * ACT), mlp(OBS + ACT, 1), mlp(OBS + ACT, 1)
    t1, t2 = mlp(OBS + ACT, 1), mlp(OBS + ACT, 1)
    critics = [*q1.parameters(), *q2.parameters()]
    targets = [*t1.parameters(), *t2.parameters()]
    optim = torch.optim.Adam([*actor.parameters(), *critics], lr=3e-4)
    obs, act, nxt = torch.randn(BATCH, OBS), torch.randn(BATCH, ACT), torch.randn(BATCH, OBS)
    reward = torch.randn(BATCH, 1)

    def step() -> None:
        with torch.no_grad():
            sa2 = torch.cat([nxt, sample(actor, nxt)], -1)
            y = reward + 0.99 * torch.min(t1(sa2), t2(sa2))
        sa = torch.cat([obs, act], -1)
        loss_q = ((q1(sa) - y) ** 2).mean() + ((q2(sa) - y) ** 2).mean()
        sa_pi = torch.cat([obs, sample(actor, obs)], -1)
        loss_pi = -torch.min(q1(sa_pi), q2(sa_pi)).mean()
        optim.zero_grad()
        (loss_q + loss_pi).backward()
        optim.step()
        with torch.no_grad():
            for p, tp in zip(critics, targets, strict=True):
                tp.lerp_(p, 0.005)

    return step


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--steps", type=int, default=200)
    args = parser.parse_args()
    torch.set_num_threads(1)
    step = floor_step()
    for _ in range(10):
        step()
    start = time.perf_counter()
    for _ in range(args.steps):
        step()
    rate = args.steps / (time.perf_counter() - start)
    print(f"plain-torch SAC step (batch {BATCH}, 2 x 256, one thread): {rate:.1f} steps/s")


if __name__ == "__main__":
    main()
