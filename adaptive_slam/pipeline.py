"""The pipeline protocol: anything that processes one scan at a time and exposes its knobs.

An environment (later issues) wraps any object implementing :class:`Pipeline` without knowing which
SLAM system it is: ``step(scan)`` returns a :class:`StepResult`, ``params`` the current knob values,
``set_params`` changes them (clamped to the declared safe ranges, out-of-range requests logged), and
``param_space`` declares names, ranges and step sizes.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Any, Protocol, TypedDict, runtime_checkable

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


#: The common stats schema: every pipeline's ``StepResult.stats`` holds at least these keys (see
#: :class:`PipelineStats` for types and units), on skipped scans too, so an environment computes
#: the racing paper's reward and observation from any pipeline without knowing which it is.
STATS_KEYS: tuple[str, ...] = (
    "icp_time_ms",
    "compute_cost",
    "residual",
    "n_down",
    "n_match",
    "iterations",
    "constrainability",
    "hessian_eigenvalues",
    "healthy",
)


class PipelineStats(TypedDict):
    """Types and meaning of the :data:`STATS_KEYS` entries of a stats record (pipelines add more).

    ``icp_time_ms`` (float): wall time of the registration, milliseconds. ``compute_cost``
    (float): a deterministic work measure of the same registration (e.g. points × iterations), so
    that rewards can be reproduced across machines. ``residual`` (float): ρ, the aggregated
    registration residual after alignment in metres (mean |r| over the matches); NaN when no
    registration ran (a skipped scan, the first scan of a SLAM run). ``n_down`` (int): points
    after downsampling / filtering. ``n_match`` (int): correspondences within the distance
    threshold. ``iterations`` (int): registration iterations. ``constrainability`` (ndarray
    (k,), values in [0, 1]): the racing paper's score, k = ``score_dim`` — [θ, x, y] in 2D,
    [θx, θy, θz, x, y, z] in 3D. ``hessian_eigenvalues`` (ndarray (k,)): ascending eigenvalues of
    the normal matrix H = JᵀJ. ``healthy`` (bool): a ground-truth-free verdict that the
    registration is trustworthy.
    """

    icp_time_ms: float
    compute_cost: float
    residual: float
    n_down: int
    n_match: int
    iterations: int
    constrainability: NDArray[np.float64]
    hessian_eigenvalues: NDArray[np.float64]
    healthy: bool


@runtime_checkable
class AdaptivePipeline(Pipeline, Protocol):
    """A :class:`Pipeline` whose stats follow :data:`STATS_KEYS` and which declares the sizes an
    environment builds its specs from: ``score_dim`` (k of the constrainability score: 3 in 2D, 6
    in 3D) and ``pose_dim`` (3 for SE(2) poses [x, y, θ], 6 for SE(3) poses, given as 4×4
    matrices)."""

    score_dim: int
    pose_dim: int


def missing_stats_keys(stats: dict[str, Any]) -> list[str]:
    """The :data:`STATS_KEYS` absent from a stats record (empty when it follows the schema)."""
    return [key for key in STATS_KEYS if key not in stats]
