"""Incremental 2D ICP SLAM: scan-to-scan / scan-to-map tracking, map filters, pose graph, view."""

from adaptive_slam.slam2d.config import LoopClosureConfig, Slam2DConfig, TrackingConfig
from adaptive_slam.slam2d.filters import MapFilterConfig, ScanFilterConfig
from adaptive_slam.slam2d.pose_graph import PoseGraph2D, PoseGraphConfig
from adaptive_slam.slam2d.slam import Slam2D

__all__ = [
    "LoopClosureConfig",
    "MapFilterConfig",
    "PoseGraph2D",
    "PoseGraphConfig",
    "ScanFilterConfig",
    "Slam2D",
    "Slam2DConfig",
    "TrackingConfig",
]
