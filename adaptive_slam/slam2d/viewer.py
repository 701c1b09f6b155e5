"""Live view of the 2D SLAM: current scan, pose, trajectory and the growing map.

matplotlib, because it is already a dependency, draws the same figure in a desktop window
(``--view``) and headless into PNG snapshots (tests, CI, remote machines) with no extra viewer
process; rerun-sdk or a Qt window would add a second code path for the headless case the paper's
Qt GUI never had.
"""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from adaptive_slam.atomic import atomic_path
from adaptive_slam.errors import AdaptiveSlamError
from adaptive_slam.geometry import se2

FloatArray = NDArray[np.float64]


def check_display() -> None:
    """Raise a one-line :class:`AdaptiveSlamError` unless matplotlib can open a window: an
    interactive backend that imports and a display it can reach. Called before any work."""
    import matplotlib

    hint = "use --snapshot-every N to write headless snapshots instead"
    try:
        backend = matplotlib.get_backend()
    except Exception as exc:  # a bad MPLBACKEND
        raise AdaptiveSlamError(f"--view: matplotlib backend: {exc}; {hint}") from None
    if backend.lower() in NON_INTERACTIVE_BACKENDS:
        raise AdaptiveSlamError(
            f"--view needs a display (matplotlib backend {backend!r} draws no window, DISPLAY="
            f"{os.environ.get('DISPLAY', '')!r}); {hint}"
        )
    import matplotlib.pyplot as plt

    try:
        fig = plt.figure()
    except Exception as exc:  # the backend imports but cannot open a window (no X server, ...)
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise AdaptiveSlamError(
            f"--view: cannot open a {backend} window: {first}; {hint}"
        ) from None
    plt.close(fig)


#: matplotlib backends that never open a window
NON_INTERACTIVE_BACKENDS = frozenset({"agg", "cairo", "pdf", "pgf", "ps", "svg", "template"})


def log_extent(
    log: Any, scan_filter: Any, *, every: int = 10, margin: float = 0.05
) -> tuple[float, float, float, float] | None:
    """Axes limits ``(xmin, xmax, ymin, ymax)`` for the live view of ``log``, known before the
    SLAM runs: the scans' points (every ``every``-th scan) placed at the log's odometry (else its
    logged poses) expressed in the SLAM's frame (the first such pose at the origin), plus
    ``margin`` of the larger side (at least 0.5 m). ``None`` when the log carries neither.
    Odometry drifts, so the estimate may still leave these limits; the viewer then grows them."""
    from adaptive_slam.slam2d.filters import scan_to_points

    scans = log.scans
    for field in ("odometry", "logged_pose"):
        posed = [s for s in scans if getattr(s, field) is not None]
        if posed:
            break
    else:
        return None
    origin_inv = se2.inverse(np.asarray(getattr(posed[0], field), dtype=float))
    poses = se2.compose_many(
        np.repeat(origin_inv[None], len(posed), 0),
        np.array([getattr(s, field) for s in posed], dtype=float),
    )
    parts = [poses[:, :2]]
    for k in range(0, len(posed), max(1, every)):
        pts, _ = scan_to_points(posed[k], scan_filter)
        if len(pts):
            parts.append(se2.transform_points(poses[k], pts))
    allp = np.vstack(parts)
    allp = allp[np.isfinite(allp).all(axis=1)]
    lo, hi = allp.min(axis=0), allp.max(axis=0)
    pad = max(0.5, margin * float((hi - lo).max()))
    lo, hi = lo - pad, hi + pad
    return (float(lo[0]), float(hi[0]), float(lo[1]), float(hi[1]))


class SlamViewer:
    """The live view: in a window (``interactive=True``) and/or into
    ``snapshot_dir/frame_NNNNNN.png`` every ``every`` scans (headless).

    Made to keep up with a real log at full rate:

    - the figure is built once; a redraw only moves its artists (``set_data``), it never clears
      and re-plots the axes;
    - the map is an image of the keyframes' points on a fixed grid, updated incrementally: a new
      keyframe's points are added to it, and the whole image is rebuilt from the keyframes only
      when the graph has moved an already drawn keyframe (a loop closure, a revision);
    - the window is redrawn at most ``max_rate_hz`` times a second and, beyond that, only as
      often as keeps drawing under ``time_budget`` of the wall-clock time (the cost of a redraw is
      measured as it runs), so the SLAM slows by at most about that fraction on any machine;
      snapshots are drawn on their own schedule (every ``every`` scans, each a full ``savefig``);
    - the axes limits are fixed before the first frame (:meth:`set_extent`, from the log's
      odometry and scans, see :func:`log_extent`) and only ever grow, in whole ``grow_step_m``,
      if the estimate leaves them (``n_extent_grows``), so snapshots read as an animation: same
      figure size, dpi, limits and scale in every frame;
    - a window redraw blits: the static part (axes, ticks, labels) is rendered once into a cached
      background, and each redraw restores it and draws only the changing artists (the map image
      among them) over it."""

    def __init__(
        self,
        *,
        interactive: bool = False,
        snapshot_dir: str | Path | None = None,
        every: int = 10,
        map_every: int = 25,
        max_rate_hz: float = 5.0,
        time_budget: float = 0.08,
        figsize: tuple[float, float] = (7.0, 7.0),
        dpi: int = 110,
        grow_step_m: float = 5.0,
    ) -> None:
        import matplotlib

        if not interactive:
            matplotlib.use("Agg", force=True)
        import matplotlib.pyplot as plt

        if interactive:
            check_display()
        self.plt = plt
        self.interactive = interactive
        self.snapshot_dir = Path(snapshot_dir) if snapshot_dir is not None else None
        if self.snapshot_dir is not None:
            self.snapshot_dir.mkdir(parents=True, exist_ok=True)
        self.every = max(1, every)
        self.map_every = max(1, map_every)  # kept for callers; the map image is incremental
        self.min_interval_s = 1.0 / max_rate_hz if max_rate_hz > 0 else 0.0
        self.time_budget = min(max(time_budget, 1e-3), 1.0)
        self.dpi = dpi
        self.figsize = figsize
        self.grow_step_m = grow_step_m
        self.fig, self.ax = plt.subplots(figsize=figsize, dpi=dpi)
        self.n_snapshots = 0
        self.n_redraws = 0
        self.n_map_rebuilds = 0
        self.n_extent_grows = 0
        self.draw_seconds = 0.0
        self.n_total: int | None = None
        self._live: dict[str, Any] | None = None
        self._background: Any = None
        self._background_size: tuple[float, ...] = ()
        self._extent: tuple[float, float, float, float] | None = None
        self._cell = 0.05
        self._grid: NDArray[np.bool_] = np.zeros((0, 0), dtype=bool)
        self._drawn_poses: FloatArray = np.zeros((0, 3))
        self._last_draw = -np.inf
        self._draw_cost = 0.0
        self._start = time.perf_counter()
        if interactive:
            # not plt.ion(): in interactive mode every artist change queues a full redraw of the
            # figure (draw_idle), which would paint over the blitted artists and cost a full draw
            plt.show(block=False)

    # --- the live figure ------------------------------------------------------------------------
    def set_extent(self, extent: tuple[float, float, float, float]) -> None:
        """Fix the axes limits ``(xmin, xmax, ymin, ymax)`` in metres before the first frame."""
        x0, x1, y0, y1 = (float(v) for v in extent)
        if not (np.isfinite([x0, x1, y0, y1]).all() and x1 > x0 and y1 > y0):
            raise AdaptiveSlamError(f"view extent {extent} is empty or not finite")
        self._extent = (x0, x1, y0, y1)
        span = max(x1 - x0, y1 - y0)
        # about one cell a pixel of the 7-inch axes: finer cells vanish when the image is drawn
        self._cell = max(0.05, span / 600.0)
        nx = int(np.ceil((x1 - x0) / self._cell))
        ny = int(np.ceil((y1 - y0) / self._cell))
        self._grid = np.zeros((ny, nx), dtype=bool)
        self._drawn_poses = np.zeros((0, 3))
        if self._live is not None:
            self._live["map"].set_data(self._grid)
            self._live["map"].set_extent((x0, x0 + nx * self._cell, y0, y0 + ny * self._cell))
            self.ax.set_xlim(x0, x1)
            self.ax.set_ylim(y0, y1)

    def _setup_live(self) -> dict[str, Any]:
        from matplotlib.lines import Line2D

        ax = self.ax
        ax.clear()
        x0, x1, y0, y1 = self._extent or (-10.0, 10.0, -10.0, 10.0)
        if self._extent is None:
            self.set_extent((x0, x1, y0, y1))
        ny, nx = self._grid.shape
        image = ax.imshow(
            self._grid,
            origin="lower",
            extent=(x0, x0 + nx * self._cell, y0, y0 + ny * self._cell),
            cmap="Greys",
            vmin=0.0,
            vmax=1.4,  # occupied cells dark grey, free/unknown white
            interpolation="nearest",
            zorder=0,
        )
        (traj,) = ax.plot([], [], "b-", lw=0.8, zorder=2)
        (scan,) = ax.plot([], [], "r.", ms=1.5, ls="none", zorder=3)
        (heading,) = ax.plot([], [], "-", color="darkorange", lw=2.0, zorder=4)
        (robot,) = ax.plot([], [], "o", color="darkorange", ms=5, zorder=4)
        ax.set_xlim(x0, x1)
        ax.set_ylim(y0, y1)
        ax.set_aspect("equal", adjustable="box")
        ax.set_autoscale_on(False)
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        handles = [
            Line2D([], [], marker="s", ls="none", color="0.45", label="map (keyframes)"),
            Line2D([], [], color="b", label="trajectory"),
            Line2D([], [], marker=".", ls="none", color="r", label="scan"),
            Line2D([], [], marker="o", color="darkorange", label="pose"),
        ]
        legend = ax.legend(handles=handles, loc="upper right", fontsize="small")
        title = ax.set_title(" \n ", fontsize="medium")  # two lines, as updates
        self.fig.tight_layout()  # once: the layout (and so the scale) never changes afterwards
        live = {
            "map": image,
            "traj": traj,
            "scan": scan,
            "heading": heading,
            "robot": robot,
            "title": title,
            # last: the map image is opaque (white where empty) and, drawn over the background,
            # would hide a legend rendered into it
            "legend": legend,
        }
        for artist in live.values():
            artist.set_animated(True)  # drawn by _blit over the cached background, in this order
        return live

    def _cells(self, points: FloatArray) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
        assert self._extent is not None
        ix = np.floor((points[:, 0] - self._extent[0]) / self._cell).astype(np.intp)
        iy = np.floor((points[:, 1] - self._extent[2]) / self._cell).astype(np.intp)
        ny, nx = self._grid.shape
        ok = (ix >= 0) & (ix < nx) & (iy >= 0) & (iy < ny)
        return iy[ok], ix[ok]

    def _grow_to(self, lo: FloatArray, hi: FloatArray) -> bool:
        """Grow the limits (in whole ``grow_step_m``) to hold the box ``lo``..``hi``."""
        assert self._extent is not None
        x0, x1, y0, y1 = self._extent
        if lo[0] >= x0 and lo[1] >= y0 and hi[0] <= x1 and hi[1] <= y1:
            return False
        step = self.grow_step_m
        new = (
            x0 if lo[0] >= x0 else x0 - step * np.ceil((x0 - lo[0]) / step),
            x1 if hi[0] <= x1 else x1 + step * np.ceil((hi[0] - x1) / step),
            y0 if lo[1] >= y0 else y0 - step * np.ceil((y0 - lo[1]) / step),
            y1 if hi[1] <= y1 else y1 + step * np.ceil((hi[1] - y1) / step),
        )
        self.set_extent(new)
        self.n_extent_grows += 1
        return True

    def _update_map(self, slam: Any, lo: FloatArray, hi: FloatArray) -> None:
        """Add new keyframes to the map image; rebuild it if a drawn keyframe has moved. The
        limits first grow (once) to hold the new points and the box ``lo``..``hi``."""
        keyframes = slam.keyframes
        poses = np.asarray(slam.graph.poses, dtype=float).reshape(-1, 3)
        n_drawn = len(self._drawn_poses)
        if n_drawn:
            moved = np.abs(poses[:n_drawn] - self._drawn_poses)
            # a cell at 10 m from the keyframe moves by half a cell for dθ = cell / 20 m
            if moved[:, :2].max() > 0.5 * self._cell or moved[:, 2].max() > self._cell / 20.0:
                self._grid[:] = False
                n_drawn = 0
                self.n_map_rebuilds += 1
        parts = [
            se2.transform_points(poses[i], keyframes[i].points)
            for i in range(n_drawn, len(keyframes))
        ]
        new = np.vstack(parts) if parts else np.zeros((0, 2))
        if len(new):
            lo, hi = np.minimum(lo, new.min(axis=0)), np.maximum(hi, new.max(axis=0))
        if self._grow_to(lo, hi) and n_drawn:
            # the grid was re-made empty: every keyframe again
            new = np.vstack(
                [
                    se2.transform_points(p, kf.points)
                    for kf, p in zip(keyframes, poses, strict=False)
                ]
            )
        self._grid[self._cells(new)] = True
        self._drawn_poses = poses[: len(keyframes)].copy()

    def wants(self, n_scan: int) -> bool:
        """Whether :meth:`update` would draw at scan ``n_scan`` (so the caller can skip
        preparing its arguments)."""
        if self.snapshot_dir is not None and n_scan % self.every == 0:
            return True
        if not self.interactive:
            return False
        wait = max(self.min_interval_s, self._draw_cost * (1.0 / self.time_budget - 1.0))
        return time.perf_counter() - self._last_draw >= wait

    def update(self, slam: Any, scan_points: FloatArray, pose: FloatArray, n_scan: int) -> None:
        """Draw the state after scan ``n_scan`` if :meth:`wants` it; ``scan_points`` in the sensor
        frame, ``pose`` the scan's pose estimate."""
        if not self.wants(n_scan):
            return
        start = time.perf_counter()
        if self._live is None:
            self._live = self._setup_live()
        live = self._live
        pose = np.asarray(pose, dtype=float)
        self._update_map(slam, pose[:2] - 1.0, pose[:2] + 1.0)
        live["map"].set_data(self._grid)
        traj = slam.trajectory().poses
        live["traj"].set_data(traj[:, 0], traj[:, 1])
        world = se2.transform_points(pose, scan_points) if len(scan_points) else np.zeros((0, 2))
        live["scan"].set_data(world[:, 0], world[:, 1])
        assert self._extent is not None
        length = 0.03 * max(self._extent[1] - self._extent[0], self._extent[3] - self._extent[2])
        tip = pose[:2] + length * np.array([np.cos(pose[2]), np.sin(pose[2])])
        live["heading"].set_data([pose[0], tip[0]], [pose[1], tip[1]])
        live["robot"].set_data([pose[0]], [pose[1]])
        total = f"/{self.n_total}" if self.n_total else ""
        rate = (n_scan + 1) / max(time.perf_counter() - self._start, 1e-9)
        live["title"].set_text(
            f"scan {n_scan}{total}  {len(slam.keyframes)} keyframes  {rate:.0f} scans/s\n"
            f"x={pose[0]:.2f} m  y={pose[1]:.2f} m  θ={np.degrees(pose[2]):.1f}°"
        )
        saving = 0.0
        if self.snapshot_dir is not None and n_scan % self.every == 0:
            t0 = time.perf_counter()
            self._set_animated(False)  # savefig leaves animated artists out
            self.save(self.snapshot_dir / f"frame_{n_scan:06d}.png")
            self._set_animated(True)
            self._background = None  # the canvas was redrawn: capture it again
            saving = time.perf_counter() - t0
        if self.interactive:
            self._blit()
            self.n_redraws += 1
        # the window's pace is set by its own cost; snapshots are paid for on their own schedule
        cost = time.perf_counter() - start - saving
        self.draw_seconds += cost
        if self.n_redraws + self.n_snapshots > 1:  # the first frame also built the figure
            self._draw_cost = cost if not self._draw_cost else 0.7 * self._draw_cost + 0.3 * cost
        self._last_draw = time.perf_counter()

    def _set_animated(self, animated: bool) -> None:
        assert self._live is not None
        for artist in self._live.values():
            artist.set_animated(animated)

    def _blit(self) -> None:
        """Redraw the window: the static part (axes, ticks, labels) is rendered once and
        kept as a background; each redraw restores it and draws only the changing artists."""
        assert self._live is not None
        canvas = self.fig.canvas
        size = tuple(self.fig.bbox.bounds)
        if self._background is None or size != self._background_size:
            canvas.draw()  # animated artists are left out of this full render
            self._background = canvas.copy_from_bbox(self.fig.bbox)  # type: ignore[attr-defined]
            self._background_size = size
        canvas.restore_region(self._background)  # type: ignore[attr-defined]
        for artist in self._live.values():
            self.fig.draw_artist(artist)
        for spine in self.ax.spines.values():  # the opaque map image covered the background's
            self.fig.draw_artist(spine)
        canvas.blit(self.fig.bbox)
        self.fig.stale = False  # drawn: nothing for the event loop to redraw
        canvas.flush_events()

    def stats(self) -> dict[str, Any]:
        """Counters of the live view for metrics.json."""
        out: dict[str, Any] = {
            "n_snapshots": self.n_snapshots,
            "view_redraws": self.n_redraws,
            "view_map_rebuilds": self.n_map_rebuilds,
            "view_extent_grows": self.n_extent_grows,
            "view_draw_seconds": round(self.draw_seconds, 3),
        }
        if self._extent is not None:
            out["view_extent_m"] = [round(v, 3) for v in self._extent]
        return out

    # --- a static figure (map.png) --------------------------------------------------------------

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
        w, h = self.fig.get_size_inches()
        shown = (float(w), float(h))
        # a window (its toolbar, the window manager) can change the figure's size by a pixel or
        # more; every PNG is drawn at the size the viewer was made with
        self.fig.set_size_inches(self.figsize, forward=False)
        try:
            with atomic_path(path) as tmp:
                self.fig.savefig(tmp, dpi=self.dpi, format="png")
        finally:
            self.fig.set_size_inches(shown, forward=False)
        self.n_snapshots += 1

    def close(self) -> None:
        """Close the figure."""
        self.plt.close(self.fig)
