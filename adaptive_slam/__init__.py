"""adaptive-slam: learned controllers that tune LiDAR SLAM pipelines while they run."""

__version__ = "0.1.0"
