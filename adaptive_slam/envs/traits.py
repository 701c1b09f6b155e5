"""What an environment offers a controller, declared on its factory: the observation keys and the
kind of action. The trainers read it from the factory a config's ``_target_`` names, so that a
controller × env pair that cannot run is refused from the config alone, before the env is built
(``adaptive_slam.trainers.controllers``)."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from enum import Enum
from typing import Any, TypeVar

__all__ = ["ActionKind", "EnvTraits", "env_traits", "traits_of"]

F = TypeVar("F", bound=Callable[..., Any])

_ATTR = "__env_traits__"


class ActionKind(str, Enum):
    """An env's action: a bounded vector (incremental parameter updates) or the binary keyframe /
    loop decisions."""

    continuous = "continuous"
    binary = "binary"


@dataclass(frozen=True)
class EnvTraits:
    """The observation keys of an env's spec, its :class:`ActionKind` and, optionally, a check
    of the factory's arguments (the composed env node as a plain mapping) that costs nothing:
    it raises ``ConfigError`` naming the key, so that ``train`` refuses it before any work."""

    observations: frozenset[str]
    action: ActionKind
    check: Callable[[Mapping[str, Any]], None] | None = None


def env_traits(
    *observations: str,
    action: ActionKind,
    check: Callable[[Mapping[str, Any]], None] | None = None,
) -> Callable[[F], F]:
    """Decorator of an env factory: declare the observation keys it provides, its action and
    the cheap check of its arguments."""

    def decorate(factory: F) -> F:
        setattr(factory, _ATTR, EnvTraits(frozenset(observations), action, check))
        return factory

    return decorate


def traits_of(factory: Any) -> EnvTraits | None:
    """The traits declared on ``factory`` (``None``: none declared)."""
    traits = getattr(factory, _ATTR, None)
    return traits if isinstance(traits, EnvTraits) else None
