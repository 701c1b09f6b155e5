"""Build the plain, frozen config dataclasses from a (Hydra-composed) nested dict.

Every key is checked against the dataclass fields and every value against the field's type and
domain, so a misspelt key, a wrong type or a value out of range (a negative distance, NaN) stops
the run before any work with a message naming the dotted key.

A schema declares the domain of each numeric field with :func:`domains` (e.g.
``@domains(max_range_m=POSITIVE)`` above ``@dataclass``); a number without a declared domain must
still be finite.
"""

from __future__ import annotations

import dataclasses
import inspect
import math
import types
import typing
from collections.abc import Callable
from enum import Enum
from typing import Any, TypeVar, Union, get_args, get_origin, get_type_hints

from adaptive_slam.errors import ConfigError

T = TypeVar("T")
C = TypeVar("C")


@dataclasses.dataclass(frozen=True)
class Domain:
    """The admissible values of a numeric setting: finite, and within [low, high] (either bound
    open where ``*_open``; ``None``: unbounded on that side)."""

    low: float | None = None
    high: float | None = None
    low_open: bool = False
    high_open: bool = False

    def __contains__(self, value: object) -> bool:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            return False
        v = float(value)
        if not math.isfinite(v):
            return False
        if self.low is not None and (v <= self.low if self.low_open else v < self.low):
            return False
        return not (self.high is not None and (v >= self.high if self.high_open else v > self.high))

    def __str__(self) -> str:
        if self.low is None and self.high is None:
            return "a finite number"
        if self.high is None:
            return f"{'>' if self.low_open else '>='} {self.low:g}"
        if self.low is None:
            return f"{'<' if self.high_open else '<='} {self.high:g}"
        left, right = "(" if self.low_open else "[", ")" if self.high_open else "]"
        return f"in {left}{self.low:g}, {self.high:g}{right}"


FINITE = Domain()
POSITIVE = Domain(0.0, low_open=True)
NON_NEGATIVE = Domain(0.0)
UNIT = Domain(0.0, 1.0)  #: a share or probability, [0, 1]
UNIT_OPEN_LOW = Domain(0.0, 1.0, low_open=True)  #: (0, 1]


def at_least(low: float) -> Domain:
    """``>= low``."""
    return Domain(low)


def in_range(low: float, high: float, *, low_open: bool = False, high_open: bool = False) -> Domain:
    """``low ≤ value ≤ high`` (bounds open as asked)."""
    return Domain(low, high, low_open, high_open)


_DOMAINS_ATTR = "__config_domains__"


def domains(**spec: Domain) -> Callable[[C], C]:
    """Decorator of a config dataclass (above ``@dataclass``) or of a factory function: declare
    the domain of numeric fields (arguments)."""

    def decorate(target: C) -> C:
        register_domains(target, **spec)
        return target

    return decorate


def _names(target: Any) -> set[str]:
    if dataclasses.is_dataclass(target) and isinstance(target, type):
        return {f.name for f in dataclasses.fields(target)}
    return set(inspect.signature(target).parameters)


def register_domains(target: Any, **spec: Domain) -> None:
    """Declare the domain of numeric fields of dataclass ``target`` or arguments of the function
    ``target`` (see :func:`domains`)."""
    unknown = sorted(set(spec) - _names(target))
    if unknown:
        raise TypeError(f"{getattr(target, '__name__', target)} has no fields {unknown}")
    setattr(target, _DOMAINS_ATTR, {**getattr(target, _DOMAINS_ATTR, {}), **spec})


def field_domains(target: Any) -> dict[str, Domain]:
    """The declared domains of ``target``'s numeric fields (or a function's arguments)."""
    return dict(getattr(target, _DOMAINS_ATTR, {}))


def enum_value(kind: type[Enum], value: Any, key: str) -> str:
    """``value`` (a member of the choice set ``kind`` or its string) as the member's string;
    :class:`ConfigError` naming ``key`` and the choices otherwise. Library configs keep the plain
    string, so that their values print, compare and serialise as before."""
    try:
        return str(kind(value).value)
    except ValueError:
        choices = ", ".join(repr(m.value) for m in kind)
        raise ConfigError(f"{key} must be one of {choices}, got {value!r}") from None


def check_domains(obj: Any, prefix: str) -> None:
    """Check every declared domain (:func:`domains`) of the dataclass instance ``obj`` — a list
    or tuple field item by item — raising :class:`ConfigError` naming ``<prefix>.<field>``: the
    ``__post_init__`` of a library config calls it, so that a config built in Python is held to
    the same rules as one composed by Hydra (``trainers.schemas.check_values`` reads the same
    domains) or built from a mapping (:func:`build_dataclass`)."""
    for name, domain in field_domains(type(obj)).items():
        value = getattr(obj, name)
        for item in value if isinstance(value, list | tuple) else [value]:
            _check_domain(f"{prefix}.{name}", item, domain)


def _check_domain(key: str, value: Any, domain: Domain) -> None:
    if value is None or isinstance(value, bool) or not isinstance(value, (int, float)):
        return
    if value not in domain:
        raise ConfigError(f"{key}: {value!r} is out of range; it must be {domain}")


def _check_value(key: str, value: Any, hint: Any) -> Any:
    origin = get_origin(hint)
    if origin is typing.Literal:
        if value not in get_args(hint):
            choices = ", ".join(repr(a) for a in get_args(hint))
            raise ConfigError(f"{key}: {value!r} is not one of {choices}")
        return value
    if origin in (Union, types.UnionType):
        args = get_args(hint)
        if value is None and type(None) in args:
            return None
        errors = []
        for arg in (a for a in args if a is not type(None)):
            try:
                return _check_value(key, value, arg)
            except ConfigError as exc:
                errors.append(str(exc))
        raise ConfigError(errors[0] if errors else f"{key}: invalid value {value!r}")
    if origin is dict:
        if not isinstance(value, dict):
            raise ConfigError(f"{key}: expected a mapping, got {value!r}")
        key_hint, value_hint = get_args(hint) or (Any, Any)
        checked = {}
        for k, v in value.items():
            _check_value(f"{key}.{k}", k, key_hint)
            checked[k] = _check_value(f"{key}.{k}", v, value_hint)
            if value_hint is float:
                _check_domain(f"{key}.{k}", checked[k], FINITE)
        return checked
    if dataclasses.is_dataclass(hint) and isinstance(hint, type):
        if not isinstance(value, dict):
            raise ConfigError(f"{key}: expected a mapping, got {value!r}")
        return build_dataclass(hint, value, prefix=key)
    if hint is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{key}: expected true/false, got {value!r}")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{key}: expected an integer, got {value!r}")
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{key}: expected a number, got {value!r}")
        return float(value)
    if hint is str:
        if not isinstance(value, str):
            raise ConfigError(f"{key}: expected a string, got {value!r}")
        return value
    return value


def build_dataclass(cls: type[T], values: dict[str, Any], prefix: str = "") -> T:
    """Instantiate dataclass ``cls`` from ``values``; unset fields keep their defaults."""
    hints = get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    kwargs: dict[str, Any] = {}
    for key, value in values.items():
        dotted = f"{prefix}.{key}" if prefix else key
        if key not in names:
            raise ConfigError(
                f"unknown config key {dotted!r}; valid keys: {', '.join(sorted(names))}"
            )
        kwargs[key] = _check_value(dotted, value, hints[key])
        _check_domain(dotted, kwargs[key], field_domains(cls).get(key, FINITE))
    try:
        return cls(**kwargs)
    except (ValueError, TypeError) as exc:
        raise ConfigError(f"{prefix or cls.__name__}: {exc}") from None
    except Exception as exc:  # the dataclasses' own validation (e.g. RegistrationError)
        if isinstance(exc, ConfigError):
            raise
        raise ConfigError(f"{prefix or cls.__name__}: {exc}") from None


def dataclass_to_dict(obj: Any) -> dict[str, Any]:
    """The inverse of :func:`build_dataclass` for writing the defaults as YAML."""
    return dataclasses.asdict(obj)
