"""The result of reading a 2D laser log: its scans plus what the reader counted on the way."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from adaptive_slam.datasets.scan import LaserScan
from adaptive_slam.geometry.trajectory import Trajectory2D


@dataclass
class ScanLog:
    """The scans of one log file (or folder) in file order, and the reader's counts.

    ``n_malformed_lines`` counts laser lines (or CSV rows) skipped in lenient mode (always 0 in
    strict mode, where they raise). ``n_invalid_beams`` counts NaN or infinite ranges over all
    scans; they are kept in ``LaserScan.ranges`` unchanged for the SLAM's range filter to drop.
    ``n_scans_out_of_order`` counts scans stamped earlier than the scan before them (kept in
    file order, never reordered); a CARMEN log's odometry stream (ODOM lines) adds
    ``n_odometry_readings``, those stamped earlier than the reading before them
    (``n_odometry_out_of_order``) and the scans whose odometry was interpolated at their own
    timestamp (``n_odometry_interpolated``).
    """

    scans: list[LaserScan]
    path: Path
    n_malformed_lines: int = 0
    n_invalid_beams: int = 0
    n_scans_out_of_order: int = 0
    n_odometry_readings: int = 0
    n_odometry_out_of_order: int = 0
    n_odometry_interpolated: int = 0

    def __post_init__(self) -> None:
        self.path = Path(self.path)

    @property
    def n_beams(self) -> int:
        """Total number of beams over all scans (valid or not)."""
        return sum(len(scan) for scan in self.scans)

    def __len__(self) -> int:
        return len(self.scans)

    def __iter__(self) -> Iterator[LaserScan]:
        return iter(self.scans)

    def __getitem__(self, index: int) -> LaserScan:
        return self.scans[index]

    def logged_trajectory(self) -> Trajectory2D | None:
        """The log's own pose of each scan that has one (CARMEN: the ``x y theta`` / laser pose).

        Poses are [x, y, theta] in metres and radians, one per scan with a ``logged_pose``, in scan
        order. Timestamps are the scans' timestamps (seconds) when they are strictly increasing
        over those scans; otherwise (repeated, zero, non-finite or out-of-order times, as in
        several real CARMEN logs) every timestamp is the scan's ``index`` as a float, so that the
        trajectory still lines up with the scans. ``None`` when no scan has a logged pose.
        """
        return _trajectory(self.scans, "logged_pose")

    def odometry_trajectory(self) -> Trajectory2D | None:
        """The odometry pose of each scan that has one; timestamps as in ``logged_trajectory``."""
        return _trajectory(self.scans, "odometry")


def scan_times(scans: list[LaserScan]) -> NDArray[np.float64]:
    """The time base of a list of scans: their timestamps (s) when finite and strictly increasing,
    else their indices as floats (several real CARMEN logs have zero, overflowing or backward
    timestamps). Estimated and reference trajectories of one log share this rule."""
    times = np.array([scan.timestamp for scan in scans], dtype=float)
    if len(times) > 1 and np.all(np.isfinite(times)) and np.all(np.diff(times) > 0):
        return times
    if len(times) == 1 and np.isfinite(times[0]):
        return times
    return np.array([scan.index for scan in scans], dtype=float)


def on_scan_clock(scans: list[LaserScan], poses: NDArray[np.float64]) -> Trajectory2D:
    """``poses`` (one per scan) on the scans' own timestamps, whatever :func:`scan_times` chose,
    without the scans whose timestamp is not finite or is shared with another scan (a look-up
    by time would be ambiguous there): what a relations file recorded on the log's clock needs."""
    times = np.array([scan.timestamp for scan in scans], dtype=float)
    _, inverse, counts = np.unique(times, return_inverse=True, return_counts=True)
    keep = np.isfinite(times) & (counts[inverse] == 1)
    return Trajectory2D(times[keep], np.asarray(poses, dtype=float)[keep])


def _trajectory(scans: list[LaserScan], attribute: str) -> Trajectory2D | None:
    chosen: list[tuple[LaserScan, NDArray[np.float64]]] = []
    for scan in scans:
        value = getattr(scan, attribute)
        if value is not None:
            chosen.append((scan, value))
    if not chosen:
        return None
    poses = np.array([value for _, value in chosen], dtype=float).reshape(-1, 3)
    return Trajectory2D(scan_times([scan for scan, _ in chosen]), poses)
