"""The non-learning baseline: the same per-scan loop and logging with a fixed (zero) action.

On ``ParamAdaptEnv`` the zero action leaves every controlled parameter at the value the front-end
was configured with (incremental actions: θ ← θ + step · 0), which is the racing paper's
static-hyperparameter baseline. The loop (:func:`run_controller`) takes any :class:`Controller`,
so a hand-written rule or a frozen learned policy is evaluated exactly like the static one.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np
from tensordict import TensorDictBase
from torchrl.envs import EnvBase
from torchrl.envs.utils import step_mdp

from .run_logger import RunLogger, env_last_info, step_row
from .signals import StopOnSignal

__all__ = ["Controller", "StaticConfig", "StaticController", "run_controller", "run_static"]


@dataclass
class StaticConfig:
    """``controller=static``: the controller's config, as ``SacConfig`` / ``PpoConfig`` are
    theirs. It has no hyper-parameters; ``seed`` / ``device`` / ``num_threads`` are the run's
    (given at build time like the learning controllers'), recorded for the summary only — a zero
    action draws no random number and runs no network."""

    seed: int = 0
    device: str = "cpu"
    num_threads: int = 1


@runtime_checkable
class Controller(Protocol):
    """Anything that picks the next scan's action: ``act(td) -> td`` reads the current observation
    tensordict and returns it (or a new one) with the env's action keys set (``"action"`` for
    ``ParamAdaptEnv``, ``"keyframe"`` / ``"loop"`` for ``KeyframeGateEnv``). It must not read the
    ``("info", ...)`` entries: those carry ground truth for loggers only."""

    def act(self, td: TensorDictBase) -> TensorDictBase: ...


class StaticController:
    """The zero action of every action key of ``env`` (``full_action_spec.zero()``): parameters
    stay at their configured values on ``ParamAdaptEnv``. On ``KeyframeGateEnv`` the zeros mean
    "skip" and "no loop search" (only the env's forced keyframes remain) — a different baseline
    from the built-in rule, so use it there knowingly."""

    def __init__(self, env: EnvBase) -> None:
        self._zero = env.full_action_spec.zero()

    def act(self, td: TensorDictBase) -> TensorDictBase:
        """Write the zero action into ``td`` and return it."""
        td.update(self._zero.clone())
        return td


def run_controller(
    env: EnvBase,
    controller: Controller,
    total_steps: int,
    logger: RunLogger | None = None,
    *,
    on_step: Callable[[int], None] | None = None,
    summary_extra: dict[str, Any] | None = None,
    max_episodes: int = 0,
) -> dict[str, Any]:
    """Step ``env`` ``total_steps`` times (or until ``max_episodes`` episodes ended, when
    positive) with ``controller``, resetting at episode ends, logging
    every step (the env's ``last_info``) and episode to ``logger``, which is closed with the
    summary. A SIGINT / SIGTERM ends the loop after the current step (the summary's
    ``"interrupted"`` and ``"signal"``; there is no checkpoint to write). Returns the summary (the
    logger's when given, else the loop's own totals)."""
    with StopOnSignal() as stopper:
        return _run_controller(
            env, controller, total_steps, logger, on_step, summary_extra, max_episodes, stopper
        )


def _run_controller(
    env: EnvBase,
    controller: Controller,
    total_steps: int,
    logger: RunLogger | None,
    on_step: Callable[[int], None] | None,
    summary_extra: dict[str, Any] | None,
    max_episodes: int,
    stopper: StopOnSignal,
) -> dict[str, Any]:
    t0 = time.perf_counter()
    td: TensorDictBase | None = None
    episodes = episode_steps = 0
    rewards: list[float] = []
    steps = 0
    for step in range(1, total_steps + 1):
        if (max_episodes > 0 and episodes >= max_episodes) or stopper.stopped:
            break
        steps = step
        if td is None:
            td = env.reset()
            episode_steps = 0
        td = env.step(controller.act(td))
        episode_steps += 1
        reward = float(td["next", "reward"].sum())
        rewards.append(reward)
        if logger is not None:
            action = {k: td.get(k) for k in env.action_keys}
            logger.log_step(
                step_row(
                    env_last_info(env),
                    step=step,
                    episode=episodes,
                    episode_step=episode_steps,
                    reward=reward,
                    **{
                        ("action" if k == "action" else f"action_{k}"): v for k, v in action.items()
                    },
                )
            )
        if bool(td["next", "done"].any()):
            if logger is not None:
                logger.log_episode({"episode": episodes, "end_step": step})
            episodes += 1
            td = None
        else:
            td = step_mdp(td, keep_other=False)
        if on_step is not None:
            on_step(step)
    wall = time.perf_counter() - t0
    summary: dict[str, Any] = {
        "steps": steps,
        "episodes_finished": episodes,
        "mean_reward": float(np.mean(rewards)) if rewards else math.nan,
        "env_steps_per_s": steps / wall if wall > 0 else math.nan,
        "run_wall_time_s": wall,
        "grad_steps": 0,
        "interrupted": stopper.stopped,
        **(summary_extra or {}),
    }
    if stopper.name is not None:
        summary["signal"] = stopper.name
    base = getattr(env, "base_env", env)
    pipeline = getattr(base, "pipeline", None)
    if pipeline is not None and hasattr(pipeline, "params"):
        summary["env_params"] = {k: float(v) for k, v in dict(pipeline.params).items()}
    if logger is not None:
        summary = logger.close(summary)
    return summary


def run_static(env: EnvBase, total_steps: int, logger: RunLogger | None = None) -> dict[str, Any]:
    """The static baseline: :func:`run_controller` with :class:`StaticController`."""
    return run_controller(
        env, StaticController(env), total_steps, logger, summary_extra={"algorithm": "static"}
    )
