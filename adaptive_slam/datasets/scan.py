"""The planar laser scan every 2D reader produces and the 2D SLAM consumes."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray


@dataclass
class LaserScan:
    """One 2D laser scan in the sensor frame.

    ``ranges`` (N,) in metres and ``angles`` (N,) in radians (0 = sensor x axis, counter-clockwise);
    ``quality`` (N,) is the sensor's per-beam quality (RPLIDAR: 0–255) or ``None`` when the format
    has
    none. ``timestamp`` in seconds. ``odometry`` and ``logged_pose`` are optional [x, y, theta]
    poses
    from the log (odometry and the log's own, e.g. SLAM-corrected, pose); the SLAM never reads
    ``logged_pose``, it is kept for evaluation. ``max_range_m`` is the sensor's range limit
    (readings at
    or beyond it are "no return"). ``source`` names the file and line for error messages.
    """

    ranges: NDArray[np.float64]
    angles: NDArray[np.float64]
    timestamp: float = 0.0
    quality: NDArray[np.float64] | None = None
    odometry: NDArray[np.float64] | None = None
    logged_pose: NDArray[np.float64] | None = None
    max_range_m: float = float("inf")
    index: int = 0
    source: str = field(default="")

    def __post_init__(self) -> None:
        self.ranges = np.asarray(self.ranges, dtype=float).reshape(-1)
        self.angles = np.asarray(self.angles, dtype=float).reshape(-1)
        if self.ranges.shape != self.angles.shape:
            raise ValueError(
                f"{self.source or 'scan'}: {len(self.ranges)} ranges but {len(self.angles)} angles"
            )
        if self.quality is not None:
            self.quality = np.asarray(self.quality, dtype=float).reshape(-1)
            if self.quality.shape != self.ranges.shape:
                raise ValueError(f"{self.source or 'scan'}: quality and ranges differ in length")

    def __len__(self) -> int:
        return len(self.ranges)

    def points(self) -> NDArray[np.float64]:
        """All beams as Cartesian points (N, 2) in the sensor frame, without any filtering."""
        return np.column_stack(
            [self.ranges * np.cos(self.angles), self.ranges * np.sin(self.angles)]
        )
