"""Simulated 2D worlds and an RPLIDAR-A1-like scanner (tests, A/B experiment, demo run)."""

from adaptive_slam.sim.room2d import (
    AB_DISPLACEMENT,
    OdometryNoise,
    RoundedLoop,
    RPLidarA1Model,
    SimulatedRun,
    World2D,
    box_segments,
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
    "make_room",
    "make_room_and_hallway",
    "polyline_segments",
    "simulate_ab_pair",
    "simulate_run",
]
