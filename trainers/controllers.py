"""Which controller runs on which env and under which trainer loop, decided from the config alone.

Every controller's config (:class:`~.static.StaticConfig`, :class:`~.sac_online.SacConfig`,
:class:`~.ppo.PpoConfig`) states what it needs from an env (:func:`needs`: observation keys and the
kind of action) and which loop runs it (:func:`loop_of`); every env factory declares what it
offers (:func:`adaptive_slam.envs.traits.env_traits`). :func:`check_pair` compares the two before
the env is built and refuses a pair that cannot run with one line naming what is missing and the
envs / experiments that fit.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from functools import cache
from importlib import resources
from typing import Any

import yaml

from adaptive_slam.envs.traits import ActionKind, EnvTraits, traits_of
from adaptive_slam.errors import ConfigError

from .ppo import PpoConfig
from .sac_online import TOKEN_KEYS, Network, SacConfig
from .static import StaticConfig

__all__ = ["Needs", "check_env", "check_pair", "env_options", "loop_of", "needs"]

#: The trainer loops (``trainer`` group ``_target_``s) by name.
LOOPS = {
    "online": "adaptive_slam.trainers.builders.run_online",
    "ppo": "adaptive_slam.trainers.builders.run_ppo",
}

_TOKENS = "an IMU window"


@dataclass(frozen=True)
class Needs:
    """What a controller needs from an env: observation keys (``what`` says it in words) and the
    action kinds it can drive."""

    observations: tuple[str, ...]
    actions: tuple[ActionKind, ...]
    what: str = ""


def needs(algorithm: Any) -> Needs:
    """What the controller of the config ``algorithm`` needs."""
    both = (ActionKind.continuous, ActionKind.binary)
    if isinstance(algorithm, StaticConfig):
        return Needs((), both)  # the zero action of any action spec
    if isinstance(algorithm, SacConfig):
        if algorithm.network == Network.shared_encoder.value:
            return Needs(TOKEN_KEYS, (ActionKind.continuous,), _TOKENS)
        return Needs(("observation",), (ActionKind.continuous,), "a state vector")
    if isinstance(algorithm, PpoConfig):
        return Needs(TOKEN_KEYS, both, _TOKENS)
    raise ConfigError(f"controller.algorithm: {type(algorithm).__name__} is not a controller")


def loop_of(algorithm: Any) -> str:
    """The ``trainer`` option whose loop runs ``algorithm``: ``online`` or ``ppo``."""
    return "ppo" if isinstance(algorithm, PpoConfig) else "online"


def _locate(target: str) -> Any:
    module, _, name = target.rpartition(".")
    try:
        return getattr(importlib.import_module(module), name)
    except (ImportError, AttributeError, ValueError):
        return None


@cache
def env_options() -> dict[str, tuple[str, EnvTraits | None]]:
    """``{option: (_target_, traits)}`` of every file of ``conf/env/``."""
    out: dict[str, tuple[str, EnvTraits | None]] = {}
    folder = resources.files("adaptive_slam.conf").joinpath("env")
    for entry in sorted(folder.iterdir(), key=lambda e: e.name):
        if not (entry.is_file() and entry.name.endswith(".yaml")):
            continue
        data = yaml.safe_load(entry.read_text()) or {}
        # an option in package `env` holds the node at its top, a `_global_` one under `env:`
        node = data["env"] if isinstance(data.get("env"), dict) else data
        target = str(node.get("_target_", ""))
        out[entry.name.removesuffix(".yaml")] = (target, traits_of(_locate(target)))
    return out


@cache
def _experiments() -> dict[str, tuple[str | None, str | None]]:
    """``{experiment: (env, controller)}`` that each file of ``conf/experiment/`` selects."""
    out: dict[str, tuple[str | None, str | None]] = {}
    folder = resources.files("adaptive_slam.conf").joinpath("experiment")
    for entry in sorted(folder.iterdir(), key=lambda e: e.name):
        if not (entry.is_file() and entry.name.endswith(".yaml")):
            continue
        chosen: dict[str, str] = {}
        for item in (yaml.safe_load(entry.read_text()) or {}).get("defaults", []):
            if isinstance(item, dict):
                for key, value in item.items():
                    chosen[str(key).removeprefix("override ").strip().lstrip("/")] = str(value)
        out[entry.name.removesuffix(".yaml")] = (chosen.get("env"), chosen.get("controller"))
    return out


def _fits(need: Needs, traits: EnvTraits | None) -> tuple[list[str], str | None]:
    """The observation keys ``traits`` lacks for ``need`` and, when its action kind does not fit,
    that kind (both empty / ``None``: it fits)."""
    if traits is None:
        return [], None  # an env that declares nothing is checked by the trainer on its specs
    missing = [k for k in need.observations if k not in traits.observations]
    action = None if traits.action in need.actions else traits.action.value
    return missing, action


def _example(controller: str, fitting: list[str]) -> str:
    """An experiment to try ``controller`` with: one that selects it, else one on a fitting env
    that selects a controller (swapped for this one on the command line)."""
    experiments = _experiments()
    for name, (_, chosen) in experiments.items():
        if chosen == controller:
            return f"experiment={name}"
    for name, (env, chosen) in experiments.items():
        if env in fitting and chosen is not None:
            return f"experiment={name} controller={controller}"
    return ""


def check_pair(controller: str, algorithm: Any, env_target: str, trainer_target: str) -> None:
    """Refuse, with a :class:`ConfigError` naming what is missing and what would fit, a
    controller (``controller`` its name, ``algorithm`` its config) that cannot run on the env
    whose factory is ``env_target`` or under the trainer loop ``trainer_target``."""
    loop = loop_of(algorithm)
    if trainer_target != LOOPS[loop]:
        have = next((n for n, t in LOOPS.items() if t == trainer_target), trainer_target)
        raise ConfigError(
            f"controller={controller} runs under trainer={loop}, not trainer={have}: "
            f"leave the trainer to the controller (controller={controller} selects it)"
        )
    envs = env_options()
    name = next((n for n, (t, _) in envs.items() if t == env_target), env_target)
    need = needs(algorithm)
    missing, action = _fits(need, traits_of(_locate(env_target)))
    if not missing and action is None:
        return
    wants = []
    if missing:
        keys = ", ".join(missing)
        wants.append(f"{need.what} ({keys})" if need.what else f"the observations {keys}")
    if action is not None:
        kinds = " or ".join(a.value for a in need.actions)
        wants.append(f"a {kinds} action (env={name}'s is {action})")
    fitting = [
        n
        for n, (_, traits) in envs.items()
        if traits is not None and _fits(need, traits) == ([], None)
    ]
    where = " or ".join(f"env={n}" for n in fitting) or "an env that has them"
    example = _example(controller, fitting)
    raise ConfigError(
        f"controller={controller} needs {' and '.join(wants)}, which env={name} does not offer: "
        f"use {where}" + (f" (e.g. {example})" if example else "")
    )


def check_env(env_target: str, node: Any) -> None:
    """The cheap check the env factory ``env_target`` declares (:class:`EnvTraits`), on its
    composed node ``node`` (a plain mapping): a wrong front-end or scenario key of the race env
    is refused before any work, naming the dotted key."""
    traits = traits_of(_locate(env_target))
    if traits is not None and traits.check is not None:
        traits.check(node)
