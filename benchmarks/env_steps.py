"""Benchmark: environment steps per second of ParamAdaptEnv on the 2D SLAM and the simulated
hallway loop, with uniformly random actions on all five Slam2D parameters.

Figures: the env's steps/s (``step`` only: parameter update, SLAM step, reward, tensordict) with
random actions and with zero actions (default parameters throughout), the bare Slam2D on the same
scans (scans/s, no env) and so the env's own cost per step; resets (simulating an episode, a new
SLAM, its first scan) are timed apart. Usage::

    python benchmarks/env_steps.py [--scans 312] [--episodes 3] [--seed 0]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from adaptive_slam.envs import ParamAdaptEnv, RewardConfig, SimulatedHallwaySource
from adaptive_slam.slam2d.slam import Slam2D

# ms per unit of Slam2D's compute_cost (points × iterations), fitted on the hallway with
# calibrate_cost_to_ms on the development machine; only the reward values depend on it
COST_TO_MS_2D = 6.5e-4


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--scans", type=int, default=312, help="scans per episode (312 = a loop)")
    parser.add_argument("--episodes", type=int, default=3)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    torch.manual_seed(args.seed)
    source = SimulatedHallwaySource(seed=args.seed, max_scans=args.scans)
    reward = RewardConfig(n_low=50, cost_to_ms=COST_TO_MS_2D)
    env = ParamAdaptEnv(lambda _: Slam2D(), source, reward, seed=args.seed)
    random = _run_env(env, args.episodes, zero=False)
    # zero actions keep the default parameters: the same SLAM work as the bare run below
    still = _run_env(
        ParamAdaptEnv(lambda _: Slam2D(), source, reward, seed=args.seed), args.episodes, zero=True
    )
    slam_s, n_scans = 0.0, 0
    for e in range(args.episodes):
        source.reset(args.seed + e)
        slam = Slam2D()
        t0 = time.perf_counter()
        while (item := source.next()) is not None:
            slam.step(item[0])
            n_scans += 1
        slam_s += time.perf_counter() - t0
    slam_ms = 1e3 * slam_s / n_scans
    print(f"{args.episodes} episodes x {args.scans} scans (hallway), Slam2D defaults otherwise")
    for name, run in (("random actions", random), ("zero actions", still)):
        print(
            f"env, {name}: {run['rate']:.1f} steps/s ({1e3 / run['rate']:.2f} ms a step); "
            f"reward mean {run['mean']:.3f} [{run['min']:.3f}, {run['max']:.3f}]"
        )
    print(f"bare Slam2D: {1e3 / slam_ms:.1f} scans/s ({slam_ms:.2f} ms a scan)")
    print(f"env overhead at equal parameters: {1e3 / still['rate'] - slam_ms:.2f} ms a step")
    print(f"reset: {random['reset_ms']:.0f} ms (simulating the episode + a new SLAM + 1st scan)")
    print(f"counters (random actions): {env.counters}")


def _run_env(env: ParamAdaptEnv, episodes: int, zero: bool) -> dict[str, float]:
    """Steps/s over ``episodes`` full episodes, the reward range and the mean reset time."""
    step_s, reset_s, rewards = 0.0, 0.0, []
    zeros = torch.zeros(env.action_spec.shape)
    for _ in range(episodes):
        t0 = time.perf_counter()
        td = env.reset()
        reset_s += time.perf_counter() - t0
        done = False
        while not done:
            td["action"] = zeros if zero else env.action_spec.rand()
            t0 = time.perf_counter()
            td = env.step(td)["next"]
            step_s += time.perf_counter() - t0
            rewards.append(float(td["reward"]))
            done = bool(td["done"])
    r = np.array(rewards)
    return {
        "rate": len(r) / step_s,
        "mean": float(r.mean()),
        "min": float(r.min()),
        "max": float(r.max()),
        "reset_ms": 1e3 * reset_s / episodes,
    }


if __name__ == "__main__":
    main()
