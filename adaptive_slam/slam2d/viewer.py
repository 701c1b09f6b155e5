"""Live view of the 2D SLAM: current scan, pose, trajectory and the growing map.

matplotlib, because it is already a dependency, draws the same figure in a desktop window
(``--view``)
and headless into PNG snapshots (tests, CI, remote machines) with no extra viewer process; rerun-sdk
or a Qt window would add a second code path for the headless case the paper's Qt GUI never had.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from adaptive_slam.atomic import atomic_path
from adaptive_slam.errors import AdaptiveSlamError
from adaptive_slam.geometry import se2

FloatArray = NDArray[np.float64]


class SlamViewer:
    """Draws SLAM state every ``every`` scans: in a window (``interactive=True``) and/or into
    ``snapshot_dir/frame_NNNNNN.png`` (headless). Map points are read from the SLAM object through
    ``global_map()`` at most every ``map_every`` scans (rebuilding the filtered map is the costly
    part)."""

    def __init__(
        self,
        *,
        interactive: bool = False,
        snapshot_dir: str | Path | None = None,
        every: int = 10,
        map_every: int = 25,
    ) -> None:
        import matplotlib

        if not interactive:
            matplotlib.use("Agg", force=True)
        import matplotlib.pyplot as plt

        if interactive and matplotlib.get_backend().lower() == "agg":
            raise AdaptiveSlamError(
                "--view needs a display (no interactive matplotlib backend); "
                "use --snapshot-every N to write headless snapshots instead"
            )
        self.plt = plt
        self.interactive = interactive
        self.snapshot_dir = Path(snapshot_dir) if snapshot_dir is not None else None
        if self.snapshot_dir is not None:
            self.snapshot_dir.mkdir(parents=True, exist_ok=True)
        self.every = max(1, every)
        self.map_every = max(1, map_every)
        self.fig, self.ax = plt.subplots(figsize=(7, 7))
        self._updates = 0
        self._map: FloatArray = np.zeros((0, 2))
        self._next_map = 0
        self.n_snapshots = 0
        if interactive:
            plt.ion()
            plt.show(block=False)

    def update(self, slam: Any, scan_points: FloatArray, pose: FloatArray, n_scan: int) -> None:
        """Redraw if ``n_scan`` is a multiple of ``every``. ``scan_points`` in the sensor frame."""
        if n_scan % self.every:
            return
        if n_scan >= self._next_map:  # rebuilding the filtered map is the costly part
            self._map = slam.global_map()
            self._next_map = n_scan + self.map_every
        self._updates += 1
        self.draw(self._map, slam.trajectory().poses, se2.transform_points(pose, scan_points), pose)
        self.ax.set_title(
            f"scan {n_scan}: x={pose[0]:.2f} m y={pose[1]:.2f} m θ={np.degrees(pose[2]):.1f}°"
        )
        if self.snapshot_dir is not None:
            self.save(self.snapshot_dir / f"frame_{n_scan:06d}.png")
        if self.interactive:
            self.plt.pause(0.001)

    def draw(
        self,
        map_points: FloatArray,
        trajectory: FloatArray,
        scan_world: FloatArray | None = None,
        pose: FloatArray | None = None,
        reference: FloatArray | None = None,
    ) -> None:
        """Draw map (grey), reference (green, optional), trajectory (blue), scan (red), pose."""
        ax = self.ax
        ax.clear()
        if len(map_points):
            ax.scatter(map_points[:, 0], map_points[:, 1], s=0.3, c="0.3", label="map")
        if reference is not None and len(reference):
            ax.plot(reference[:, 0], reference[:, 1], "g-", lw=0.8, label="reference")
        if len(trajectory):
            ax.plot(trajectory[:, 0], trajectory[:, 1], "b-", lw=0.8, label="trajectory")
        if scan_world is not None and len(scan_world):
            ax.scatter(scan_world[:, 0], scan_world[:, 1], s=1.5, c="r", label="scan")
        if pose is not None:
            ax.arrow(
                pose[0],
                pose[1],
                0.5 * np.cos(pose[2]),
                0.5 * np.sin(pose[2]),
                width=0.05,
                color="b",
            )
        ax.set_aspect("equal")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.legend(loc="upper right", fontsize="small", markerscale=5)

    def save(self, path: str | Path) -> None:
        """Write the current figure to ``path`` (PNG), atomically."""
        with atomic_path(path) as tmp:
            self.fig.savefig(tmp, dpi=110, format="png")
        self.n_snapshots += 1

    def close(self) -> None:
        """Close the figure."""
        self.plt.close(self.fig)
