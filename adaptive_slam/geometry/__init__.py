"""Planar and spatial geometry: the SE(2) pose type and trajectory I/O."""

from adaptive_slam.geometry import se2
from adaptive_slam.geometry.trajectory import Trajectory2D, read_trajectory, write_tum

__all__ = ["se2", "Trajectory2D", "read_trajectory", "write_tum"]
