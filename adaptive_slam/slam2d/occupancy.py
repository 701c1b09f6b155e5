"""The occupancy grid of a 2D SLAM run, in the format ROS ``map_server`` / Nav2 load.

Every keyframe's beams are cast, at the keyframe's optimised pose, into a log-odds grid
(Thrun, Burgard & Fox, *Probabilistic Robotics*, §9.2): the cell of a beam's end point gains
``logit(p_hit)``, each cell the beam crosses up to one cell short of it ``logit(p_miss)`` (a
beam grazing a wall would otherwise clear the wall cells next to its end), and every cell stays
within ``[logit(p_min), logit(p_max)]`` after each keyframe. The defaults are OctoMap's sensor
model (Hornung et al. 2013): hit 0.7, miss 0.4, clamping 0.12 / 0.97. A keyframe updates a
cell once at most (its end points win over its misses), so the many beams that cross the cells
next to the sensor do not count as many observations. A beam's cells are those of a DDA walk,
one sample per cell along the beam's major axis: the 8-connected cells Bresenham's line gives,
vectorised over all beams of a keyframe with numpy. Beams without a return (filtered out
before they reach a keyframe) mark nothing.

``map.pgm`` holds the classes as ``map_saver`` writes them in trinary mode (0 occupied, 254
free, 205 unknown; top row = largest y), and ``map.yaml`` the ``image``, ``mode``,
``resolution``, ``origin`` (the lower-left pixel's corner, ``[x, y, yaw]``), ``negate``,
``occupied_thresh`` and ``free_thresh`` that ``map_server`` reads; a cell is occupied where its
probability exceeds ``occupied_thresh``, free where it is below ``free_thresh``, unknown
otherwise, which is what ``map_server`` reads back from those pixel values.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from adaptive_slam.atomic import atomic_open, atomic_path
from adaptive_slam.config_build import POSITIVE, domains, in_range
from adaptive_slam.errors import ConfigError
from adaptive_slam.geometry import se2

FloatArray = NDArray[np.float64]

OPEN_UNIT = in_range(0.0, 1.0, low_open=True, high_open=True)

#: Unknown cells around the observed area, on each side.
PAD_CELLS = 10
#: The largest grid built (a 0.05 m grid of 350 m × 350 m); a finer resolution over a larger
#: area is a configuration error naming ``slam.grid.resolution_m``.
MAX_CELLS = 50_000_000

#: Pixel values of ``map_saver``'s trinary images.
PIXEL_OCCUPIED, PIXEL_FREE, PIXEL_UNKNOWN = 0, 254, 205
#: Cell classes of :meth:`OccupancyGrid.classes` (those of a ROS ``nav_msgs/OccupancyGrid``).
OCCUPIED, FREE, UNKNOWN = 100, 0, -1


@domains(
    resolution_m=POSITIVE,
    p_hit=OPEN_UNIT,
    p_miss=OPEN_UNIT,
    p_min=OPEN_UNIT,
    p_max=OPEN_UNIT,
    occupied_thresh=OPEN_UNIT,
    free_thresh=OPEN_UNIT,
)
@dataclass(frozen=True)
class GridConfig:
    """The occupancy grid written as ``map.pgm`` / ``map.yaml`` (see the module docstring):
    cell size ``resolution_m``; the sensor model's hit and miss probabilities and the clamping
    bounds; the classification thresholds written into ``map.yaml``."""

    resolution_m: float = 0.05
    p_hit: float = 0.7
    p_miss: float = 0.4
    p_min: float = 0.12
    p_max: float = 0.97
    occupied_thresh: float = 0.65
    free_thresh: float = 0.196

    def __post_init__(self) -> None:  # build_dataclass names the key's prefix
        if not self.p_miss < 0.5 < self.p_hit:
            raise ValueError(f"p_miss={self.p_miss:g} < 0.5 < p_hit={self.p_hit:g} must hold")
        if not self.p_min < 0.5 < self.p_max:
            raise ValueError(f"p_min={self.p_min:g} < 0.5 < p_max={self.p_max:g} must hold")
        if not self.free_thresh < self.occupied_thresh:
            raise ValueError(
                f"free_thresh={self.free_thresh:g} must be below "
                f"occupied_thresh={self.occupied_thresh:g}"
            )


def logit(p: float) -> float:
    """The log-odds of probability ``p``."""
    return math.log(p / (1.0 - p))


@dataclass
class OccupancyGrid:
    """Log-odds ``log_odds`` (H, W), row 0 at the smallest y; ``origin`` (2,) the world
    position of cell (0, 0)'s lower-left corner; square cells of ``resolution_m``."""

    log_odds: NDArray[np.float32]
    origin: FloatArray
    resolution_m: float

    @property
    def shape(self) -> tuple[int, int]:
        h, w = self.log_odds.shape
        return int(h), int(w)

    def probabilities(self) -> FloatArray:
        """Occupancy probability of every cell (H, W); 0.5 where nothing was observed."""
        return 1.0 / (1.0 + np.exp(-self.log_odds.astype(np.float64)))

    def classes(self, config: GridConfig) -> NDArray[np.int8]:
        """:data:`OCCUPIED`, :data:`FREE` or :data:`UNKNOWN` per cell (H, W), by the thresholds."""
        p = self.probabilities()
        out = np.full(p.shape, UNKNOWN, dtype=np.int8)
        out[p < config.free_thresh] = FREE
        out[p > config.occupied_thresh] = OCCUPIED
        return out

    def cell_of(self, xy: FloatArray) -> NDArray[np.int64]:
        """(row, col) of the cells holding world points ``xy`` (N, 2); may lie outside."""
        ij = np.floor(
            (np.asarray(xy, dtype=float).reshape(-1, 2) - self.origin) / self.resolution_m
        )
        return ij[:, ::-1].astype(np.int64)


def build_grid(
    poses: FloatArray, scans: list[FloatArray], config: GridConfig | None = None
) -> OccupancyGrid:
    """Cast every scan's beams (``scans[k]``: end points (N_k, 2) in the sensor frame) from its
    sensor pose ``poses[k]`` [x, y, theta] into a log-odds grid (see the module docstring)."""
    cfg = config or GridConfig()
    poses = np.asarray(poses, dtype=float).reshape(-1, 3)
    if len(poses) != len(scans):
        raise ValueError(f"{len(poses)} poses but {len(scans)} scans")
    res = float(cfg.resolution_m)
    ends = [
        se2.transform_points(p, np.asarray(s, dtype=float).reshape(-1, 2))
        for p, s in zip(poses, scans, strict=True)
    ]
    every = np.vstack([poses[:, :2], *ends]) if len(poses) else np.zeros((1, 2))
    lo = (np.floor(every.min(axis=0) / res) - PAD_CELLS) * res
    hi_cells = np.floor((every.max(axis=0) - lo) / res).astype(np.int64) + 1 + PAD_CELLS
    width, height = int(hi_cells[0]), int(hi_cells[1])
    if width * height > MAX_CELLS:
        raise ConfigError(
            f"slam.grid.resolution_m={res:g}: the map's {width * res:.0f} m × "
            f"{height * res:.0f} m would take {width * height:,} cells (at most {MAX_CELLS:,}); "
            "choose a coarser resolution"
        )
    grid = np.zeros(height * width, dtype=np.float32)
    l_hit, l_miss = logit(cfg.p_hit), logit(cfg.p_miss)
    l_min, l_max = logit(cfg.p_min), logit(cfg.p_max)
    for pose, end in zip(poses, ends, strict=True):
        if not len(end):
            continue
        start = (pose[:2] - lo) / res  # continuous cell coordinates
        stop = (end - lo) / res
        hit = _linear(np.floor(stop).astype(np.int64), width)
        miss = _linear(_ray_cells(start, stop), width)
        hit = np.unique(hit)
        miss = np.setdiff1d(np.unique(miss), hit, assume_unique=True)
        grid[miss] += l_miss
        grid[hit] += l_hit
        touched = np.concatenate([miss, hit])
        grid[touched] = np.clip(grid[touched], l_min, l_max)
    return OccupancyGrid(grid.reshape(height, width), lo, res)


def _linear(cells: NDArray[np.int64], width: int) -> NDArray[np.int64]:
    return cells[:, 1] * width + cells[:, 0]


def _ray_cells(start: FloatArray, stops: FloatArray) -> NDArray[np.int64]:
    """The (ix, iy) cells every beam from ``start`` (2,) to ``stops`` (B, 2) crosses before its
    end, in cell coordinates: one sample per cell along each beam's major axis, up to one cell
    short of the end (a beam grazing a wall would otherwise clear the wall's cells next to its
    end point: the end points of a wall scatter over two cells)."""
    delta = stops - start
    length = np.hypot(delta[:, 0], delta[:, 1])
    delta = delta * (np.maximum(length - 1.0, 0.0) / np.maximum(length, 1e-12))[:, None]
    steps = np.maximum(np.ceil(np.abs(delta).max(axis=1)), 1).astype(np.int64)
    beam = np.repeat(np.arange(len(stops)), steps)
    first = np.repeat(np.cumsum(steps) - steps, steps)
    t = (np.arange(len(beam)) - first) / steps[beam]
    return np.floor(start + t[:, None] * delta[beam]).astype(np.int64)


def write_map(grid: OccupancyGrid, config: GridConfig, pgm: Path, yaml_path: Path) -> None:
    """Write ``pgm`` (binary PGM, trinary pixel values) and ``yaml_path`` (its ``map_server``
    description, naming ``pgm`` by its file name), each atomically."""
    classes = grid.classes(config)
    image: NDArray[np.uint8] = np.full(classes.shape, PIXEL_UNKNOWN, dtype=np.uint8)
    image[classes == FREE] = PIXEL_FREE
    image[classes == OCCUPIED] = PIXEL_OCCUPIED
    image = image[::-1].copy()  # the image's top row is the largest y
    h, w = image.shape
    header = f"P5\n# CREATOR: adaptive-slam {grid.resolution_m:.3f} m/pix\n{w} {h}\n255\n"
    with atomic_path(pgm) as tmp, open(tmp, "wb") as handle:
        handle.write(header.encode("ascii"))
        handle.write(image.tobytes())
    x, y = (float(v) for v in grid.origin)
    text = (
        f"image: {pgm.name}\n"
        "mode: trinary\n"
        f"resolution: {grid.resolution_m!r}\n"
        f"origin: [{x!r}, {y!r}, 0.0]\n"
        "negate: 0\n"
        f"occupied_thresh: {config.occupied_thresh!r}\n"
        f"free_thresh: {config.free_thresh!r}\n"
    )
    with atomic_open(yaml_path) as handle:
        handle.write(text)


def grid_metrics(grid: OccupancyGrid, config: GridConfig) -> dict[str, float | int]:
    """The grid's fields in ``metrics.json``."""
    classes = grid.classes(config)
    h, w = grid.shape
    return {
        "grid_resolution_m": grid.resolution_m,
        "grid_width_cells": w,
        "grid_height_cells": h,
        "grid_cells_occupied": int((classes == OCCUPIED).sum()),
        "grid_cells_free": int((classes == FREE).sum()),
        "grid_cells_unknown": int((classes == UNKNOWN).sum()),
    }
