"""The pipeline protocol: anything that processes one scan at a time and exposes its knobs.

An environment (later issues) wraps any object implementing :class:`Pipeline` without knowing which
SLAM system it is: ``step(scan)`` returns a :class:`StepResult`, ``params`` the current knob values,
``set_params`` changes them (clamped to the declared safe ranges, out-of-range requests logged), and
``param_space`` declares names, ranges and step sizes.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from adaptive_slam.errors import ConfigError

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ParamSpec:
    """One tunable parameter: safe range [low, high] and the step size of one unit of action."""

    name: str
    low: float
    high: float
    step: float
    integer: bool = False

    def clamp(self, value: float) -> float:
        """``value`` clamped to [low, high] (rounded for integer parameters)."""
        v = min(max(float(value), self.low), self.high)
        return float(round(v)) if self.integer else v


@dataclass
class StepResult:
    """Outcome of one scan: the pose estimate ([x, y, θ] in 2D) and a flat stats record."""

    pose: NDArray[np.float64]
    stats: dict[str, Any] = field(default_factory=dict)
    skipped: bool = False


@runtime_checkable
class Pipeline(Protocol):
    """What every SLAM / localization pipeline offers to a controller."""

    def step(self, scan: Any) -> StepResult: ...

    @property
    def params(self) -> dict[str, float]: ...

    def set_params(self, **values: float) -> dict[str, float]: ...

    @property
    def param_space(self) -> tuple[ParamSpec, ...]: ...


def clamp_params(
    space: tuple[ParamSpec, ...], values: dict[str, float]
) -> tuple[dict[str, float], list[str]]:
    """Clamp requested values to their specs; returns the clamped values and log messages for each
    value that was outside its range. Unknown names raise :class:`ConfigError`."""
    specs = {s.name: s for s in space}
    out: dict[str, float] = {}
    notes: list[str] = []
    for name, value in values.items():
        if name not in specs:
            raise ConfigError(f"unknown parameter {name!r}; known: {', '.join(sorted(specs))}")
        clamped = specs[name].clamp(value)
        if clamped != float(value):
            notes.append(f"{name}={value} outside [{specs[name].low}, {specs[name].high}]")
            log.info("clamped %s=%s to %s", name, value, clamped)
        out[name] = clamped
    return out, notes
