"""Trajectory accuracy metrics: the Kümmerle et al. 2009 relations metric, ATE and RPE via evo."""

from adaptive_slam.metrics.ate import (
    RelativePoseErrorResult,
    TrajectoryErrorResult,
    ate,
    rpe,
    to_evo,
)
from adaptive_slam.metrics.relations import (
    RelationArrays,
    RelationsLike,
    RelationsResult,
    relations_from_trajectory,
    relations_metric,
    relations_metric_from,
)

__all__ = [
    "RelationArrays",
    "RelationsLike",
    "RelationsResult",
    "RelativePoseErrorResult",
    "TrajectoryErrorResult",
    "ate",
    "relations_from_trajectory",
    "relations_metric",
    "relations_metric_from",
    "rpe",
    "to_evo",
]
