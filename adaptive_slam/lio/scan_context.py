"""Scan Context place recognition (Kim & Kim, IROS 2018), written here.

There is no well-kept Python package of it (the authors' code is C++/MATLAB, and the PyPI
releases that wrap it are unmaintained or bundle ROS), so this follows the public reference
implementation (``irapkaist/scancontext``, ``Scancontext.cpp``) with its constants:

- descriptor: the sensor-frame cloud in polar bins, ``n_rings`` = 20 rings out to
  ``max_radius_m`` = 80 m × ``n_sectors`` = 60 sectors of azimuth, each bin the largest point
  height (z + ``lidar_height_m`` = 2.0, so that the ground counts), 0 where empty;
- ring key: each ring's mean over its sectors (rotation invariant), the retrieval key;
- sector key: each sector's mean over its rings, for a fast first column alignment;
- distance: ``1 − mean cosine similarity`` of the columns that are non-empty in both
  descriptors, minimised over column shifts searched within ``search_ratio`` = 0.1 of the
  sectors around the sector-key alignment; the best shift gives the yaw between the two scans;
- retrieval: the ``n_candidates`` = 10 nearest ring keys among the eligible (older) entries,
  each scored by the distance; a match when the best one is below ``distance_threshold``
  (the reference uses 0.13, SC-LIO-SAM 0.2–0.3).

Ring keys are compared by brute force (a few thousand keyframes × 20 numbers), which needs no
tree rebuilds, unlike the reference's periodically rebuilt KD-tree.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class ScanContextConfig:
    """The descriptor and retrieval constants (see the module docstring)."""

    n_rings: int = 20
    n_sectors: int = 60
    max_radius_m: float = 80.0
    lidar_height_m: float = 2.0
    search_ratio: float = 0.1
    n_candidates: int = 10
    distance_threshold: float = 0.2


def descriptor(points: FloatArray, cfg: ScanContextConfig = ScanContextConfig()) -> FloatArray:
    """The Scan Context (n_rings, n_sectors) of a sensor-frame cloud (N, 3)."""
    x, y, z = points[:, 0], points[:, 1], points[:, 2] + cfg.lidar_height_m
    r = np.hypot(x, y)
    theta = np.mod(np.degrees(np.arctan2(y, x)), 360.0)
    keep = (r < cfg.max_radius_m) & (r > 0.0)
    ring = np.clip(np.ceil(r[keep] / cfg.max_radius_m * cfg.n_rings).astype(int), 1, cfg.n_rings)
    sector = np.clip(np.ceil(theta[keep] / 360.0 * cfg.n_sectors).astype(int), 1, cfg.n_sectors)
    desc = np.full(cfg.n_rings * cfg.n_sectors, -1000.0)
    np.maximum.at(desc, (ring - 1) * cfg.n_sectors + (sector - 1), z[keep])
    desc[desc == -1000.0] = 0.0
    out: FloatArray = desc.reshape(cfg.n_rings, cfg.n_sectors)
    return out


def ring_key(desc: FloatArray) -> FloatArray:
    """Each ring's mean over its sectors (n_rings,)."""
    out: FloatArray = desc.mean(axis=1)
    return out


def sector_key(desc: FloatArray) -> FloatArray:
    """Each sector's mean over its rings (n_sectors,)."""
    out: FloatArray = desc.mean(axis=0)
    return out


def _column_distances(query: FloatArray, shifted: FloatArray) -> FloatArray:
    """``1 − mean cosine similarity`` of ``query`` (R, S) against each of ``shifted`` (M, R, S)
    over the columns non-empty in both (1 where none is)."""
    nq = np.linalg.norm(query, axis=0)[None]
    nc = np.linalg.norm(shifted, axis=1)
    ok = (nq > 0) & (nc > 0)
    dots = np.einsum("rs,mrs->ms", query, shifted)
    cos = np.where(ok, dots / np.where(ok, nq * nc, 1.0), 0.0)
    n_ok = ok.sum(axis=1)
    out: FloatArray = np.where(n_ok > 0, 1.0 - cos.sum(axis=1) / np.maximum(n_ok, 1), 1.0)
    return out


def distance(
    query: FloatArray, candidate: FloatArray, cfg: ScanContextConfig = ScanContextConfig()
) -> tuple[float, int]:
    """Scan Context distance of two descriptors and the column shift s that attains it
    (``query ≈ np.roll(candidate, s, axis=1)``)."""
    n = query.shape[1]
    vq, vc = sector_key(query), sector_key(candidate)
    cols = np.arange(n)
    # row s of the circulant: np.roll(vc, s)
    circulant = vc[(cols[None, :] - cols[:, None]) % n]
    first = int(np.argmin(np.linalg.norm(circulant - vq[None], axis=1)))
    half = max(int(round(0.5 * cfg.search_ratio * n)), 1)
    shifts = np.arange(first - half, first + half + 1) % n
    shifted = candidate[:, (cols[None, :] - shifts[:, None]) % n].transpose(1, 0, 2)
    d = _column_distances(query, shifted)
    best = int(np.argmin(d))
    return float(d[best]), int(shifts[best])


def shift_to_yaw(shift: int, cfg: ScanContextConfig = ScanContextConfig()) -> float:
    """The yaw (rad, in (−π, π]) of the query sensor relative to the candidate sensor for a
    column shift: the query's sectors lag the candidate's by the yaw, so yaw = −shift·360°/n."""
    yaw = -2.0 * np.pi * shift / cfg.n_sectors
    return float(np.arctan2(np.sin(yaw), np.cos(yaw)))


@dataclass(frozen=True)
class Retrieval:
    """The best Scan Context match of a query: the entry's ``index``, the ``distance``, the
    column ``shift`` and the ``yaw`` (rad) of the query relative to it; ``index`` −1 when no
    entry was eligible."""

    index: int
    distance: float
    shift: int
    yaw: float


class ScanContextDatabase:
    """Descriptors and ring keys of the keyframes, in insertion order."""

    def __init__(self, cfg: ScanContextConfig = ScanContextConfig()) -> None:
        self.cfg = cfg
        self.descriptors: list[FloatArray] = []
        self._keys = np.zeros((0, cfg.n_rings))

    def __len__(self) -> int:
        return len(self.descriptors)

    def add(self, points: FloatArray) -> FloatArray:
        """Add the descriptor of a sensor-frame cloud; returns it."""
        desc = descriptor(points, self.cfg)
        self.descriptors.append(desc)
        self._keys = np.vstack([self._keys, ring_key(desc)[None]])
        return desc

    def query(self, desc: FloatArray, eligible: NDArray[np.bool_]) -> Retrieval:
        """The best match of ``desc`` among the entries where ``eligible`` (len(self),) is true:
        the ``n_candidates`` nearest ring keys, each scored by :func:`distance`."""
        idx = np.flatnonzero(eligible[: len(self)])
        if len(idx) == 0:
            return Retrieval(-1, 2.0, 0, 0.0)
        d_key = np.linalg.norm(self._keys[idx] - ring_key(desc)[None], axis=1)
        k = min(self.cfg.n_candidates, len(idx))
        near = idx[np.argpartition(d_key, k - 1)[:k]]
        best = Retrieval(-1, 2.0, 0, 0.0)
        for i in near:
            d, s = distance(desc, self.descriptors[int(i)], self.cfg)
            if d < best.distance:
                best = Retrieval(int(i), d, s, shift_to_yaw(s, self.cfg))
        return best
