"""Simulated 2D worlds and an RPLIDAR-A1-like scanner (tests, A/B experiment, demo run)."""

from adaptive_slam.sim.room2d import (
    AB_DISPLACEMENT,
    OdometryNoise,
    RoundedLoop,
    RPLidarA1Model,
    SimulatedRun,
    World2D,
    box_segments,
    integrate_odometry,
    make_room,
    make_room_and_hallway,
    polyline_segments,
    simulate_ab_pair,
    simulate_run,
)

__all__ = [
    "AB_DISPLACEMENT",
    "OdometryNoise",
    "RoundedLoop",
    "RPLidarA1Model",
    "SimulatedRun",
    "World2D",
    "box_segments",
    "integrate_odometry",
    "make_room",
    "make_room_and_hallway",
    "polyline_segments",
    "simulate_ab_pair",
    "simulate_run",
]

# the race car and its IMU (3D racing simulation)
from adaptive_slam.sim.imu import (  # noqa: E402
    ImuData,
    ImuNoise,
    read_imu_csv,
    simulate_imu,
    write_imu_csv,
)
from adaptive_slam.sim.vehicle import (  # noqa: E402
    Drive,
    DriveConfig,
    LoopPath,
    select_line,
    simulate_drive,
    speed_profile,
)

__all__ += [
    "Drive",
    "DriveConfig",
    "ImuData",
    "ImuNoise",
    "LoopPath",
    "read_imu_csv",
    "select_line",
    "simulate_drive",
    "simulate_imu",
    "speed_profile",
    "write_imu_csv",
]

# the race-track world (TUMFTM layouts, seeded scenery) and the simulated 3D LiDAR
from adaptive_slam.sim.lidar3d import LidarModel, cast_scan  # noqa: E402
from adaptive_slam.sim.track import (  # noqa: E402
    Track,
    available_tracks,
    read_raceline,
    read_track,
    resolve_track,
)
from adaptive_slam.sim.track_world import TrackWorld  # noqa: E402
from adaptive_slam.sim.world_config import (  # noqa: E402
    LABELS,
    SECTION_KINDS,
    StructureDensity,
    WorldConfig,
)

__all__ += [
    "LABELS",
    "SECTION_KINDS",
    "LidarModel",
    "StructureDensity",
    "Track",
    "TrackWorld",
    "WorldConfig",
    "available_tracks",
    "cast_scan",
    "read_raceline",
    "read_track",
    "resolve_track",
]
