"""The LiDAR-inertial SLAM back-end (issue 16 A): IMU preintegration (``imu``), the keyframe
factor graph on GTSAM iSAM2 (``graph``), the IMU-seeded front-end pieces (``frontend``), Scan
Context (``scan_context``), the decision hooks a controller can take over (``decisions``) and
the SLAM system that composes them (``slam``). ``synthetic`` makes a small in-memory drive for
tests and benchmarks."""

from adaptive_slam.lio.decisions import (
    DecisionLog,
    Decisions,
    HeuristicDecisions,
    KeyframeCandidate,
    LoopCandidate,
)
from adaptive_slam.lio.slam import LioConfig, LioSlam, LioSource, run

__all__ = [
    "DecisionLog",
    "Decisions",
    "HeuristicDecisions",
    "KeyframeCandidate",
    "LioConfig",
    "LioSlam",
    "LioSource",
    "LoopCandidate",
    "run",
]
