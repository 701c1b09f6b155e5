"""LOAM-style feature extraction (Zhang & Singh 2014) on the rings of a 3D LiDAR sweep.

Each point gets LOAM's smoothness ``c_i = ‖Σ_{j∈S}(X_j − X_i)‖ / (|S|·‖X_i‖)`` over the
``|S| = 2·half_window`` neighbours on its ring (points ordered by column); sharp points (large
``c``) become edge features, smooth points (small ``c``) planar features. These are the
"edge feature threshold" and "surface/planarity threshold" of the racing paper's Table I, which its
policy adapts online.

Measured scale (synthetic 64-ring scenes, see ``FeatureConfig``): ``c`` is dimensionless and,
being normalised by range, small — ≤ 7e-4 on noise-free flat walls and floors, 8e-3 (2048
columns) to 1.6e-2 (1024 columns) at a 90° corner, since the window's spatial extent grows with
the angular step between columns, and 0.07–0.9 next to depth jumps. Range noise σ adds roughly
``0.8·σ / range``: with σ = 1 cm, flat points have a median of 7e-4 (walls) – 1.2e-3 (floor).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from adaptive_slam.datasets.pointcloud import PointCloudScan
from adaptive_slam.errors import ConfigError

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]

LABEL_UNDEFINED = -1  # curvature undefined (window incomplete, zero range, non-finite point)
LABEL_NONE = 0  # defined but neither sharp nor flat enough, or rejected (occlusion, sector cap)
LABEL_EDGE = 1
LABEL_PLANAR = 2

# Defaults from curvature measured on synthetic 64-ring scenes (FeatureConfig has the numbers):
# the edge threshold sits below every noise-free 90° corner (≥ 7e-3) and above 99 % of flat
# points under 1 cm range noise; the planar one above all noise-free flat points (≤ 7e-4) and
# the median of flat points under 2 cm noise.
DEFAULT_EDGE_THRESHOLD = 5e-3
DEFAULT_PLANAR_THRESHOLD = 2e-3


def _check_ring_inputs(
    points: ArrayLike, ring: ArrayLike, column: ArrayLike
) -> tuple[FloatArray, IntArray, IntArray]:
    """Points (N, 3) float64 and ring/column (N,) integer arrays; ``ValueError`` naming the bad
    argument."""
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim == 1 and pts.size == 0:
        pts = pts.reshape(0, 3)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"points must have shape (N, 3), got {pts.shape}")
    out = []
    for name, value in (("ring", ring), ("column", column)):
        a = np.asarray(value)
        if a.shape != (len(pts),):
            raise ValueError(f"{name} must have shape ({len(pts)},), got {a.shape}")
        if a.size and not np.issubdtype(a.dtype, np.integer):
            if not np.array_equal(a, np.round(a)):
                raise ValueError(f"{name} must hold integers")
        out.append(a.astype(np.intp))
    return pts, out[0], out[1]


@dataclass
class _RingOrder:
    """Finite points sorted by (ring, column) and cut into gap-free segments.

    ``order`` (m,) indices into the input; ``seg_start``/``seg_end`` (m,) the sorted positions
    [start, end) of each point's segment."""

    order: IntArray
    seg_start: IntArray
    seg_end: IntArray


def _ring_order(
    points: FloatArray, ring: IntArray, column: IntArray, max_column_gap: int
) -> _RingOrder:
    """Sort the finite points by (ring, column) and split each ring where the column jumps by
    more than ``max_column_gap`` (points lost to dropout or no return), so that no smoothness
    window spans a hole."""
    finite = np.flatnonzero(np.isfinite(points).all(axis=1))
    order = finite[np.lexsort((column[finite], ring[finite]))]
    m = len(order)
    starts = np.ones(m, dtype=bool)  # True where a new segment begins
    if m > 1:
        r, c = ring[order], column[order]
        starts[1:] = (r[1:] != r[:-1]) | (np.diff(c) > max_column_gap)
    first = np.flatnonzero(starts)
    last = np.append(first[1:], m)
    seg = np.cumsum(starts) - 1
    return _RingOrder(order, first[seg], last[seg])


def _curvature_sorted(points: FloatArray, ro: _RingOrder, half_window: int) -> FloatArray:
    """LOAM smoothness of the points in ``ro``'s sorted order (m,), NaN where undefined."""
    x = points[ro.order]
    m = len(x)
    curv = np.full(m, np.nan)
    pos = np.arange(m)
    h = half_window
    k = pos[(pos - h >= ro.seg_start) & (pos + h < ro.seg_end)]  # complete windows only
    if len(k) == 0:
        return curv
    csum = np.zeros((m + 1, 3))
    np.cumsum(x, axis=0, out=csum[1:])
    # Σ_{j∈S}(X_j − X_i) = Σ_{j=i−h}^{i+h} X_j − (2h + 1) X_i  (the j = i term is zero)
    diff = csum[k + h + 1] - csum[k - h] - (2 * h + 1) * x[k]
    rng = np.linalg.norm(x[k], axis=1)  # ‖X_i‖
    num = np.linalg.norm(diff, axis=1)
    c = np.full(len(k), np.nan)
    np.divide(num, 2 * h * rng, out=c, where=rng > 0)  # |S| = 2h
    curv[k] = c
    return curv


def ring_curvature(
    points: ArrayLike,
    ring: ArrayLike,
    column: ArrayLike,
    half_window: int = 5,
    max_column_gap: int = 2,
) -> FloatArray:
    """LOAM's smoothness per point (N,) float64, dimensionless, in the input order.

    ``points`` (N, 3) m in the sensor frame, ``ring`` (N,) beam index and ``column`` (N,) azimuth
    index. Per ring, points are ordered by column and ``c_i = ‖Σ_{j∈S}(X_j − X_i)‖ / (|S|·‖X_i‖)``
    with ``S`` the ``half_window`` points on either side (``|S| = 2·half_window``). NaN where the
    window is incomplete: within ``half_window`` of a ring end (rings are not wrapped around), of a
    break where the column jumps by more than ``max_column_gap`` (one missing column is bridged
    with the default 2), or for zero-range and non-finite points. Vectorised over all points.
    """
    pts, r, c = _check_ring_inputs(points, ring, column)
    if half_window < 1:
        raise ValueError(f"half_window must be >= 1, got {half_window}")
    if max_column_gap < 1:
        raise ValueError(f"max_column_gap must be >= 1, got {max_column_gap}")
    ro = _ring_order(pts, r, c, max_column_gap)
    out = np.full(len(pts), np.nan)
    out[ro.order] = _curvature_sorted(pts, ro, half_window)
    return out


def estimate_rings(
    points: ArrayLike,
    n_rings: int | None = None,
    *,
    elevation_range_rad: tuple[float, float] | None = None,
    min_ring_gap_rad: float = float(np.deg2rad(0.1)),
) -> NDArray[np.int32]:
    """Ring index (N,) int32 of each point from its elevation angle ``atan2(z, ‖(x, y)‖)``, ring 0
    the lowest beam; −1 for non-finite or zero-range points.

    With ``n_rings``, beams are assumed evenly spaced between ``elevation_range_rad`` (lowest,
    highest beam, radians; default the scan's own extreme elevations) and each point is rounded to
    the nearest of the ``n_rings`` beams — right for evenly spaced sensors (VLP-16, Ouster), wrong
    where a beam is missing at the scan's extremes and no range is given. Without ``n_rings`` the
    sorted elevations are clustered: a new ring starts wherever consecutive elevations differ by
    more than ``min_ring_gap_rad`` (default 0.1°, below the 0.33–2° beam spacing of common
    sensors), which handles uneven spacing as long as each ring's elevation spread is smaller.
    """
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    out = np.full(len(pts), -1, dtype=np.int32)
    horiz = np.hypot(pts[:, 0], pts[:, 1])
    ok = np.flatnonzero(np.isfinite(pts).all(axis=1) & ((horiz > 0) | (pts[:, 2] != 0)))
    if len(ok) == 0:
        return out
    elev = np.arctan2(pts[ok, 2], horiz[ok])
    if n_rings is not None:
        if n_rings < 1:
            raise ValueError(f"n_rings must be >= 1, got {n_rings}")
        lo, hi = elevation_range_rad or (float(elev.min()), float(elev.max()))
        if n_rings == 1 or hi <= lo:
            out[ok] = 0
            return out
        step = (hi - lo) / (n_rings - 1)
        out[ok] = np.clip(np.rint((elev - lo) / step), 0, n_rings - 1).astype(np.int32)
        return out
    if not min_ring_gap_rad > 0:
        raise ValueError(f"min_ring_gap_rad must be positive, got {min_ring_gap_rad}")
    srt = np.argsort(elev, kind="stable")
    new_ring = np.concatenate([[False], np.diff(elev[srt]) > min_ring_gap_rad])
    ring_sorted = np.cumsum(new_ring).astype(np.int32)
    ring_ok = np.empty(len(ok), dtype=np.int32)
    ring_ok[srt] = ring_sorted
    out[ok] = ring_ok
    return out


def estimate_columns(
    points: ArrayLike, ring: ArrayLike, n_columns: int | None = None
) -> NDArray[np.int32]:
    """Column index (N,) int32 of each point from its azimuth ``atan2(y, x)`` ∈ (−π, π]; −1 for
    non-finite points or ``ring < 0``.

    With ``n_columns`` the azimuth is binned into that many equal sectors from −π. Without it,
    the angular step is estimated as the median azimuth difference between consecutive points of
    one ring, and each point's azimuth, counted from its ring's first point, is rounded to
    multiples of it (column 0 is then each ring's first point), so missing points show as gaps
    (which ``ring_curvature`` treats as breaks when wider than its ``max_column_gap``).
    """
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    rg = np.asarray(ring).reshape(-1)
    if rg.shape != (len(pts),):
        raise ValueError(f"ring must have shape ({len(pts)},), got {rg.shape}")
    out = np.full(len(pts), -1, dtype=np.int32)
    ok = np.flatnonzero(np.isfinite(pts).all(axis=1) & (rg >= 0))
    if len(ok) == 0:
        return out
    az = np.arctan2(pts[ok, 1], pts[ok, 0]) + np.pi  # [0, 2π]
    if n_columns is not None:
        if n_columns < 1:
            raise ValueError(f"n_columns must be >= 1, got {n_columns}")
        col = np.floor(az / (2 * np.pi) * n_columns)
        out[ok] = np.clip(col, 0, n_columns - 1).astype(np.int32)
        return out
    rg_ok = rg[ok].astype(np.intp)
    srt = np.lexsort((az, rg_ok))
    same_ring = rg_ok[srt][1:] == rg_ok[srt][:-1]
    steps = np.diff(az[srt])[same_ring]
    steps = steps[steps > 1e-9]  # coincident azimuths (duplicates) say nothing about the step
    step = float(np.median(steps)) if len(steps) else 2 * np.pi
    # measured from each ring's first azimuth: a sensor firing half-way between multiples of the
    # step would otherwise round either way and fake duplicates and gaps
    first = np.full(int(rg_ok.max()) + 1, np.inf)
    np.minimum.at(first, rg_ok, az)
    out[ok] = np.rint((az - first[rg_ok]) / step).astype(np.int32)
    return out


@dataclass(frozen=True)
class FeatureConfig:
    """Parameters of ``extract_features`` (thresholds dimensionless, LOAM smoothness units).

    ``edge_threshold``: a point is an edge if its curvature is above it (raising it accepts only
    sharper edges, so fewer edge points); ``planar_threshold``: planar if below it (lowering it
    accepts only flatter points, so fewer planar points); must be ≤ ``edge_threshold``.
    ``half_window`` neighbours per side (LOAM: 5); ``max_column_gap`` as ``ring_curvature``.
    ``max_edge_per_sector`` / ``max_planar_per_sector``: keep at most that many sharpest edge /
    flattest planar points in each of ``n_sectors`` equal azimuth sectors of each ring (LOAM: 6
    sectors; ``None`` keeps all). ``occlusion_ratio``: two ring neighbours whose ranges differ by
    more than this fraction of the nearer range form a depth jump, and the ``half_window`` points
    on its far side cannot be edges (LOAM's occluded-point rejection; ``None`` disables it).
    ``keep_undefined``: points with undefined curvature go to ``planar_idx`` (label stays −1)
    instead of being discarded. ``n_rings`` / ``n_columns``: passed to ``estimate_rings`` /
    ``estimate_columns`` when the scan has no ring / column (``None`` estimates them).

    Defaults, from a synthetic 64-ring sensor (elevations −24.8°…2°, 1.7 m high) in a 20×16×4 m
    room and a street with parked cars: noise-free flat walls/floors have curvature ≤ 7e-4, 90°
    corners 8.0e-3 (2048 columns) / 1.56e-2 (1024 columns), depth-jump points 0.07–0.9. With
    σ = 1 cm range noise flat points reach p50 7e-4–1.2e-3, p95 2.2e-3–3.9e-3 and 1 % exceed
    5e-3; with σ = 2 cm 13 % exceed 5e-3 and half stay below 2e-3. Hence edge 5e-3 (every corner,
    ~1 % false edges at 1 cm noise) and planar 2e-3 (all noise-free, 79 % / 50 % of flat points
    at 1 / 2 cm noise). Corner values scale with the column step (halve at 2× finer columns), noise
    as ``0.8·σ / range``, so retune the edge threshold for other sensors.
    """

    edge_threshold: float = DEFAULT_EDGE_THRESHOLD
    planar_threshold: float = DEFAULT_PLANAR_THRESHOLD
    half_window: int = 5
    max_edge_per_sector: int | None = None
    max_planar_per_sector: int | None = None
    n_sectors: int = 6
    max_column_gap: int = 2
    occlusion_ratio: float | None = 0.1
    keep_undefined: bool = False
    n_rings: int | None = None
    n_columns: int | None = None

    def __post_init__(self) -> None:
        def bad(key: str, why: str) -> ConfigError:
            return ConfigError(f"{key}={getattr(self, key)!r}: {why}")

        for key in ("edge_threshold", "planar_threshold"):
            value = getattr(self, key)
            if not (np.isfinite(value) and value >= 0):
                raise bad(key, "must be a finite non-negative number")
        if self.planar_threshold > self.edge_threshold:
            raise bad("planar_threshold", f"must not exceed edge_threshold={self.edge_threshold!r}")
        for key in ("half_window", "n_sectors", "max_column_gap"):
            if getattr(self, key) < 1:
                raise bad(key, "must be >= 1")
        for key in ("max_edge_per_sector", "max_planar_per_sector", "n_rings", "n_columns"):
            value = getattr(self, key)
            if value is not None and value < 0:
                raise bad(key, "must be >= 0 or None")
        if self.occlusion_ratio is not None and not self.occlusion_ratio > 0:
            raise bad("occlusion_ratio", "must be positive or None")

    def extract(self, scan: PointCloudScan) -> FeatureSet:
        """``extract_features`` of ``scan`` with this configuration."""
        return extract_features(scan, **asdict(self))


@dataclass
class FeatureSet:
    """Features of one scan: ``edge_idx`` / ``planar_idx`` (int64 indices into the scan's points,
    ascending), ``curvature`` (N,) float64 (NaN where undefined), ``labels`` (N,) int8 (1 edge,
    2 planar, 0 neither, −1 undefined), and the ``ring`` / ``column`` (N,) int32 used (the
    scan's own or estimated; −1 for unusable points)."""

    edge_idx: NDArray[np.int64]
    planar_idx: NDArray[np.int64]
    curvature: FloatArray
    labels: NDArray[np.int8]
    ring: NDArray[np.int32]
    column: NDArray[np.int32]
    config: FeatureConfig = field(default_factory=FeatureConfig)

    @property
    def is_edge(self) -> NDArray[np.bool_]:
        """(N,) True for edge points (``source_is_edge`` of ``correspondences_for_score``)."""
        return self.labels == LABEL_EDGE


def _top_k_per_group(
    candidates: IntArray, groups: IntArray, values: FloatArray, k: int, largest: bool
) -> IntArray:
    """The ``candidates`` kept when each group keeps its ``k`` largest (or smallest) ``values``."""
    if len(candidates) == 0:
        return candidates
    g = groups[candidates]
    v = values[candidates]
    srt = np.lexsort((-v if largest else v, g))
    g_sorted = g[srt]
    first = np.concatenate([[True], g_sorted[1:] != g_sorted[:-1]])
    group_start = np.maximum.accumulate(np.where(first, np.arange(len(srt)), 0))
    rank = np.arange(len(srt)) - group_start
    return np.sort(candidates[srt[rank < k]])


def extract_features(
    scan: PointCloudScan,
    edge_threshold: float = DEFAULT_EDGE_THRESHOLD,
    planar_threshold: float = DEFAULT_PLANAR_THRESHOLD,
    half_window: int = 5,
    max_edge_per_sector: int | None = None,
    max_planar_per_sector: int | None = None,
    n_sectors: int = 6,
    max_column_gap: int = 2,
    occlusion_ratio: float | None = 0.1,
    keep_undefined: bool = False,
    n_rings: int | None = None,
    n_columns: int | None = None,
) -> FeatureSet:
    """Edge and planar features of ``scan`` (points in the sensor frame, metres).

    Curvature is ``ring_curvature`` over the scan's ``ring`` / ``column`` (estimated from elevation
    and azimuth with ``estimate_rings(n_rings)`` / ``estimate_columns(n_columns)`` when ``None``).
    A point is EDGE if curvature > ``edge_threshold`` and it is not on the far side of a depth jump
    (occlusion rejection), PLANAR if curvature < ``planar_threshold``, otherwise discarded (label
    0); undefined curvature is discarded (label −1) unless ``keep_undefined``, which adds those
    points to ``planar_idx``. Optional per-sector caps keep the sharpest edges / flattest planar
    points. Parameters are described in ``FeatureConfig`` (``ConfigError`` on invalid values).
    """
    cfg = FeatureConfig(
        edge_threshold=edge_threshold,
        planar_threshold=planar_threshold,
        half_window=half_window,
        max_edge_per_sector=max_edge_per_sector,
        max_planar_per_sector=max_planar_per_sector,
        n_sectors=n_sectors,
        max_column_gap=max_column_gap,
        occlusion_ratio=occlusion_ratio,
        keep_undefined=keep_undefined,
        n_rings=n_rings,
        n_columns=n_columns,
    )
    pts = scan.points
    n = len(pts)
    ring = (
        estimate_rings(pts, cfg.n_rings)
        if scan.ring is None
        else np.asarray(scan.ring, dtype=np.int32)
    )
    column = (
        estimate_columns(pts, ring, cfg.n_columns)
        if scan.column is None
        else np.asarray(scan.column, dtype=np.int32)
    )
    usable = np.isfinite(pts).all(axis=1) & (ring >= 0) & (column >= 0)
    pts_u = np.where(usable[:, None], pts, np.nan)  # unusable points: excluded like non-finite
    r, c = ring.astype(np.intp), column.astype(np.intp)
    ro = _ring_order(pts_u, r, c, cfg.max_column_gap)
    curv_sorted = _curvature_sorted(pts_u, ro, cfg.half_window)
    curvature = np.full(n, np.nan)
    curvature[ro.order] = curv_sorted

    defined = np.isfinite(curvature)
    with np.errstate(invalid="ignore"):
        edge = defined & (curvature > cfg.edge_threshold)
        planar = defined & (curvature < cfg.planar_threshold)

    if cfg.occlusion_ratio is not None and len(ro.order) > 1:
        # the far side of a depth jump has a large curvature only because the window reaches the
        # occluding foreground; it is no geometric edge and moves as the sensor moves
        rng = np.linalg.norm(pts[ro.order], axis=1)
        a = np.arange(len(rng) - 1)
        pair = (a + 1) < ro.seg_end[a]  # consecutive and in the same segment
        jump = pair & (
            np.abs(rng[a + 1] - rng[a]) > cfg.occlusion_ratio * np.minimum(rng[a], rng[a + 1])
        )
        occluded = np.zeros(len(rng), dtype=bool)
        right_far = np.flatnonzero(jump & (rng[a + 1] > rng[a])) + 1  # far side after the jump
        left_far = np.flatnonzero(jump & (rng[a + 1] <= rng[a]))  # far side before it
        for off in range(cfg.half_window):
            pos = right_far + off
            pos = pos[pos < ro.seg_end[right_far]]
            occluded[pos] = True
            pos = left_far - off
            pos = pos[pos >= ro.seg_start[left_far]]
            occluded[pos] = True
        edge[ro.order[occluded]] = False

    if cfg.max_edge_per_sector is not None or cfg.max_planar_per_sector is not None:
        az = np.arctan2(pts[:, 1], pts[:, 0]) + np.pi
        sector = np.clip((az / (2 * np.pi) * cfg.n_sectors).astype(np.intp), 0, cfg.n_sectors - 1)
        group = np.where(usable, r, 0) * cfg.n_sectors + np.where(usable, sector, 0)
        if cfg.max_edge_per_sector is not None:
            keep = _top_k_per_group(
                np.flatnonzero(edge), group, curvature, cfg.max_edge_per_sector, largest=True
            )
            edge[:] = False
            edge[keep] = True
        if cfg.max_planar_per_sector is not None:
            keep = _top_k_per_group(
                np.flatnonzero(planar), group, curvature, cfg.max_planar_per_sector, largest=False
            )
            planar[:] = False
            planar[keep] = True

    labels = np.full(n, LABEL_NONE, dtype=np.int8)
    labels[~defined] = LABEL_UNDEFINED
    labels[edge] = LABEL_EDGE
    labels[planar] = LABEL_PLANAR
    planar_sel = planar | (~defined if cfg.keep_undefined else np.zeros(n, dtype=bool))
    return FeatureSet(
        edge_idx=np.flatnonzero(edge).astype(np.int64),
        planar_idx=np.flatnonzero(planar_sel).astype(np.int64),
        curvature=curvature,
        labels=labels,
        ring=ring,
        column=column,
        config=cfg,
    )
