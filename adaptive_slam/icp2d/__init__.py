"""2D scan matching: the AGV paper's three ICP variants behind ``register()``, plus a correlative
(multi-resolution, branch-and-bound) matcher for large initial errors."""

from adaptive_slam.icp2d.correlative import (
    CorrelativeOptions,
    CorrelativeResult,
    LikelihoodGrid,
    correlative_match,
)
from adaptive_slam.icp2d.matchers import (
    VARIANTS,
    IcpOptions,
    RegistrationResult,
    register,
)
from adaptive_slam.icp2d.target import TargetCloud, as_target, estimate_normals_2d

__all__ = [
    "CorrelativeOptions",
    "CorrelativeResult",
    "LikelihoodGrid",
    "correlative_match",
    "VARIANTS",
    "IcpOptions",
    "RegistrationResult",
    "TargetCloud",
    "as_target",
    "estimate_normals_2d",
    "register",
]
