"""The 3D scan type shared by the simulator, the KITTI / PCD readers and the LiDAR front-end."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray


@dataclass
class PointCloudScan:
    """One 3D LiDAR sweep in the sensor frame.

    ``points`` (N, 3) float64 metres; ``times`` (N,) seconds since the sweep start (``None`` when
    unknown, e.g. a PCD file); ``ring`` (N,) beam index and ``column`` (N,) azimuth index of each
    point (``None`` when unknown — the feature stage then estimates rings from elevation);
    ``intensity`` (N,) optional; ``stamp`` the sweep start time in seconds; ``index`` its position
    in the sequence.
    """

    points: NDArray[np.float64]
    stamp: float = 0.0
    index: int = 0
    times: NDArray[np.float64] | None = None
    ring: NDArray[np.int32] | None = None
    column: NDArray[np.int32] | None = None
    intensity: NDArray[np.float32] | None = None

    def __post_init__(self) -> None:
        self.points = np.asarray(self.points, dtype=np.float64).reshape(-1, 3)
        n = len(self.points)
        for name in ("times", "ring", "column", "intensity"):
            value = getattr(self, name)
            if value is not None and len(value) != n:
                raise ValueError(f"{name} has {len(value)} entries for {n} points")

    def __len__(self) -> int:
        return len(self.points)

    def select(self, mask: NDArray[np.bool_]) -> PointCloudScan:
        """The scan restricted to ``mask`` (boolean or index array), all fields kept aligned."""

        def pick(a: NDArray | None) -> NDArray | None:
            return None if a is None else a[mask]

        return PointCloudScan(
            self.points[mask],
            self.stamp,
            self.index,
            pick(self.times),
            pick(self.ring),
            pick(self.column),
            pick(self.intensity),
        )
