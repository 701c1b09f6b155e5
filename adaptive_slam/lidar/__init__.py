"""3D LiDAR front-end: the constrainability score and LOAM-style ring features."""

from adaptive_slam.lidar.constrainability import (
    NearestNeighbourIndex,
    ScoreInputs,
    constrainability_diagonal,
    constrainability_score,
    correspondences_for_score,
    hessian_eigenvalues,
    normal_matrix,
    score_from_diagonal,
)
from adaptive_slam.lidar.features import (
    DEFAULT_EDGE_THRESHOLD,
    DEFAULT_PLANAR_THRESHOLD,
    LABEL_EDGE,
    LABEL_NONE,
    LABEL_PLANAR,
    LABEL_UNDEFINED,
    FeatureConfig,
    FeatureSet,
    estimate_columns,
    estimate_rings,
    extract_features,
    ring_curvature,
)

__all__ = [
    "DEFAULT_EDGE_THRESHOLD",
    "DEFAULT_PLANAR_THRESHOLD",
    "LABEL_EDGE",
    "LABEL_NONE",
    "LABEL_PLANAR",
    "LABEL_UNDEFINED",
    "FeatureConfig",
    "FeatureSet",
    "NearestNeighbourIndex",
    "ScoreInputs",
    "constrainability_diagonal",
    "constrainability_score",
    "correspondences_for_score",
    "estimate_columns",
    "estimate_rings",
    "extract_features",
    "hessian_eigenvalues",
    "normal_matrix",
    "ring_curvature",
    "score_from_diagonal",
]
