"""LOAM-style ring features: the smoothness on hand-made rings, a simulated 16-ring sensor in a
room (corners are edges, wall middles planar), threshold monotonicity, occlusion rejection,
sector caps, and ring / column estimation from elevation and azimuth."""

from __future__ import annotations

import numpy as np
import pytest

from adaptive_slam.datasets.pointcloud import PointCloudScan
from adaptive_slam.errors import ConfigError
from adaptive_slam.lidar import (
    DEFAULT_EDGE_THRESHOLD,
    DEFAULT_PLANAR_THRESHOLD,
    LABEL_EDGE,
    LABEL_NONE,
    LABEL_PLANAR,
    LABEL_UNDEFINED,
    FeatureConfig,
    estimate_columns,
    estimate_rings,
    extract_features,
    ring_curvature,
)

N_COLS = 1800  # a VLP-16 at 10 Hz: 0.2° between columns
ELEVATIONS_DEG = np.arange(-15.0, 16.0, 2.0)  # its 16 beams
SENSOR = np.array([0.7, -0.4, 0.0])  # off-centre, 1 m above the floor
ROOM_LO = np.array([-5.0, -4.0, -1.0]) - SENSOR  # the 10 × 8 × 3 m room, sensor frame
ROOM_HI = np.array([5.0, 4.0, 2.0]) - SENSOR


def room_scan(sigma: float = 0.0, seed: int = 0) -> PointCloudScan:
    """A 16-ring, 1800-column sweep from inside the room (ray-cast), ring 0 the lowest beam."""
    e = np.deg2rad(ELEVATIONS_DEG)
    a = -np.pi + (np.arange(N_COLS) + 0.5) * 2 * np.pi / N_COLS
    E, A = np.meshgrid(e, a, indexing="ij")
    d = np.stack([np.cos(E) * np.cos(A), np.cos(E) * np.sin(A), np.sin(E)], -1).reshape(-1, 3)
    with np.errstate(divide="ignore"):
        t = np.where(d > 0, ROOM_HI / d, np.where(d < 0, ROOM_LO / d, np.inf)).min(axis=1)
    t = t + sigma * np.random.default_rng(seed).standard_normal(len(t))
    ring = np.repeat(np.arange(len(e)), N_COLS).astype(np.int32)
    column = np.tile(np.arange(N_COLS), len(e)).astype(np.int32)
    return PointCloudScan(d * t[:, None], ring=ring, column=column)


def room_parts(scan: PointCloudScan) -> tuple[np.ndarray, np.ndarray]:
    """Masks of the room scan: (points nearest each vertical corner line, one per corner and
    ring, on rings that hit the corner between floor and ceiling), (wall points ≥ 1 m from
    corners, ≥ 0.5 m from floor and ceiling, ≥ 10 columns from the ring ends)."""
    x, y, z = scan.points.T
    dx = np.minimum(x - ROOM_LO[0], ROOM_HI[0] - x)
    dy = np.minimum(y - ROOM_LO[1], ROOM_HI[1] - y)
    dz = np.minimum(z - ROOM_LO[2], ROOM_HI[2] - z)
    on_wall = (np.minimum(dx, dy) < 1e-9) & (dz > 1e-9)
    corner = np.zeros(len(scan), dtype=bool)
    to_corner = np.full(len(scan), np.inf)  # horizontal distance to the nearest corner line
    for cx in (ROOM_LO[0], ROOM_HI[0]):
        for cy in (ROOM_LO[1], ROOM_HI[1]):
            dist = np.hypot(x - cx, y - cy)
            to_corner = np.minimum(to_corner, dist)
            for r in range(len(ELEVATIONS_DEG)):
                m = np.flatnonzero((scan.ring == r) & on_wall)
                k = m[np.argmin(dist[m])]
                if dist[k] < 0.05:
                    corner[k] = True
    assert scan.column is not None
    away = (scan.column >= 10) & (scan.column < N_COLS - 10)
    wall_mid = on_wall & (to_corner > 1.0) & (dz > 0.5) & away
    return corner, wall_mid


def test_line_has_zero_curvature_and_ends_are_undefined() -> None:
    k = np.arange(30, dtype=float)
    pts = np.column_stack([10 + 0.1 * k, np.full(30, 5.0), np.zeros(30)])
    c = ring_curvature(pts, np.zeros(30, int), np.arange(30))
    assert np.all(np.isnan(c[:5])) and np.all(np.isnan(c[-5:]))
    np.testing.assert_allclose(c[5:-5], 0.0, atol=1e-12)


def test_right_angle_corner_by_hand() -> None:
    # corner X_i = (10, 10, 0), arms of 5 points spaced s = 0.1 along −x and −y:
    # Σ_j (X_j − X_i) = s·(1+…+5)·((−1, 0, 0) + (0, −1, 0)) → norm 15·s·√2;
    # c = 15·s·√2 / (|S| = 10 · ‖X_i‖ = 10·√2) = 15·s/100 = 0.015
    s = 0.1
    left = [(10 - s * k, 10, 0) for k in range(5, 0, -1)]
    right = [(10, 10 - s * k, 0) for k in range(1, 6)]
    pts = np.array([*left, (10, 10, 0), *right], dtype=float)
    c = ring_curvature(pts, np.zeros(11, int), np.arange(11))
    assert c[5] == pytest.approx(0.015, rel=1e-12)
    assert np.isnan(np.delete(c, 5)).all()


def test_order_rings_and_gaps() -> None:
    k = np.arange(40)
    pts = np.column_stack([10 + 0.1 * k, np.zeros(40), np.zeros(40)])
    col = k.copy()
    col[20:] += 5  # a 6-column hole (no returns) between points 19 and 20
    c = ring_curvature(pts, np.zeros(40, int), col)
    assert np.isnan(c[15:25]).all()  # windows reaching across the hole
    assert np.isfinite(c[5:15]).all() and np.isfinite(c[25:35]).all()
    # one missing column is bridged by the default max_column_gap = 2
    col1 = k.copy()
    col1[20:] += 1
    assert np.isfinite(ring_curvature(pts, np.zeros(40, int), col1)[5:35]).all()
    # input order does not matter, and two rings never share a window
    perm = np.random.default_rng(0).permutation(80)
    pts2 = np.vstack([pts, pts + [0, 0, 1.0]])[perm]
    ring2 = np.repeat([0, 1], 40)[perm]
    col2 = np.tile(k, 2)[perm]
    c2 = ring_curvature(pts2, ring2, col2)
    np.testing.assert_allclose(c2[ring2 == 0][np.argsort(col2[ring2 == 0])][5:35], 0.0, atol=1e-12)
    with pytest.raises(ValueError, match="ring"):
        ring_curvature(pts, np.zeros(3, int), col)
    with pytest.raises(ValueError, match="points"):
        ring_curvature(pts[:, :2], np.zeros(40, int), col)


def test_room_corners_are_edges_and_wall_middles_planar() -> None:
    scan = room_scan()
    corner, wall_mid = room_parts(scan)
    assert corner.sum() >= 30 and wall_mid.sum() > 3000
    feats = extract_features(scan)
    assert feats.labels.dtype == np.int8 and feats.labels.shape == (len(scan),)
    assert np.all(feats.labels[corner] == LABEL_EDGE)
    assert np.all(feats.labels[wall_mid] == LABEL_PLANAR)
    # the measured curvatures behind the defaults (0.2° columns, noise-free)
    assert feats.curvature[corner].min() > 1.5 * DEFAULT_EDGE_THRESHOLD
    assert np.nanmax(feats.curvature[wall_mid]) < 0.5 * DEFAULT_PLANAR_THRESHOLD
    np.testing.assert_array_equal(feats.edge_idx, np.flatnonzero(feats.labels == LABEL_EDGE))
    np.testing.assert_array_equal(feats.planar_idx, np.flatnonzero(feats.labels == LABEL_PLANAR))
    np.testing.assert_array_equal(feats.is_edge, feats.labels == LABEL_EDGE)
    # ring ends are undefined: rings are not wrapped around
    assert np.all(feats.labels[feats.column < 5] == LABEL_UNDEFINED)


def test_thresholds_are_monotone() -> None:
    scan = room_scan(sigma=0.005)
    edges = [
        extract_features(scan, edge_threshold=t, planar_threshold=1e-4).edge_idx
        for t in (1e-3, 2e-3, 5e-3, 8e-3, 1e-2)
    ]
    counts = [len(e) for e in edges]
    assert all(a >= b for a, b in zip(counts, counts[1:], strict=False)), counts
    assert counts[0] > counts[-1] > 0
    for lo, hi in zip(edges, edges[1:], strict=False):  # sharper edges are a subset
        assert np.isin(hi, lo).all()
    planar_counts = [
        len(extract_features(scan, edge_threshold=0.1, planar_threshold=t).planar_idx)
        for t in (4e-3, 2e-3, 1e-3, 5e-4, 2e-4)
    ]
    assert all(a >= b for a, b in zip(planar_counts, planar_counts[1:], strict=False))
    assert planar_counts[0] > planar_counts[-1] > 0


def test_occluded_side_of_a_depth_jump_is_not_an_edge() -> None:
    # one ring: a foreground arc at 5 m, then the background at 10 m
    a = np.deg2rad(0.2) * np.arange(100)
    r = np.where(np.arange(100) < 50, 5.0, 10.0)
    pts = np.column_stack([r * np.cos(a), r * np.sin(a), np.zeros(100)])
    scan = PointCloudScan(pts, ring=np.zeros(100, np.int32), column=np.arange(100, dtype=np.int32))
    off = extract_features(scan, occlusion_ratio=None)
    on = extract_features(scan)
    assert np.all(off.labels[45:55] == LABEL_EDGE)  # both sides of the jump look sharp
    assert np.all(on.labels[50:55] == LABEL_NONE)  # the background next to it does not count
    assert np.all(on.labels[45:50] == LABEL_EDGE)  # the foreground's silhouette still does
    assert on.curvature[49] > 0.1


def test_sector_caps_keep_the_sharpest() -> None:
    scan = room_scan(sigma=0.005)
    full = extract_features(scan)
    capped = extract_features(scan, max_edge_per_sector=2, max_planar_per_sector=50)
    assert np.isin(capped.edge_idx, full.edge_idx).all()
    az = np.arctan2(scan.points[:, 1], scan.points[:, 0]) + np.pi
    sector = np.minimum((az / (2 * np.pi) * 6).astype(int), 5)
    assert scan.ring is not None
    groups = scan.ring * 6 + sector
    assert np.bincount(groups[capped.edge_idx]).max() <= 2
    assert np.bincount(groups[capped.planar_idx]).max() <= 50
    # the kept edge of a group is at least as sharp as every dropped one of it
    for g in np.unique(groups[capped.edge_idx]):
        kept = capped.edge_idx[groups[capped.edge_idx] == g]
        dropped = np.setdiff1d(full.edge_idx[groups[full.edge_idx] == g], kept)
        if len(dropped):
            assert full.curvature[kept].min() >= full.curvature[dropped].max()


def test_keep_undefined() -> None:
    scan = room_scan()
    feats = extract_features(scan, keep_undefined=True)
    undefined = np.flatnonzero(feats.labels == LABEL_UNDEFINED)
    assert len(undefined) > 0 and np.isin(undefined, feats.planar_idx).all()
    assert len(extract_features(scan).planar_idx) == len(feats.planar_idx) - len(undefined)


def test_bad_config() -> None:
    with pytest.raises(ConfigError, match="planar_threshold"):
        FeatureConfig(edge_threshold=0.01, planar_threshold=0.02)
    with pytest.raises(ConfigError, match="half_window"):
        FeatureConfig(half_window=0)
    with pytest.raises(ConfigError, match="edge_threshold"):
        extract_features(room_scan(), edge_threshold=float("nan"))


def test_config_extract_matches_the_function() -> None:
    scan = room_scan()
    cfg = FeatureConfig(edge_threshold=1e-2, planar_threshold=1e-4, max_edge_per_sector=3)
    a = cfg.extract(scan)
    b = extract_features(scan, edge_threshold=1e-2, planar_threshold=1e-4, max_edge_per_sector=3)
    np.testing.assert_array_equal(a.labels, b.labels)
    assert a.config == cfg


def test_rings_and_columns_estimated_when_missing() -> None:
    scan = room_scan(sigma=0.005)
    assert scan.ring is not None and scan.column is not None
    bare = PointCloudScan(scan.points)
    np.testing.assert_array_equal(estimate_rings(bare.points), scan.ring)  # gap clustering
    np.testing.assert_array_equal(estimate_rings(bare.points, n_rings=16), scan.ring)  # binning
    np.testing.assert_array_equal(estimate_columns(bare.points, scan.ring, N_COLS), scan.column)
    # the estimated step: columns counted from each ring's first point
    np.testing.assert_array_equal(estimate_columns(bare.points, scan.ring), scan.column)
    feats_bare = extract_features(bare)
    feats = extract_features(scan)
    np.testing.assert_array_equal(feats_bare.labels, feats.labels)
    np.testing.assert_array_equal(feats_bare.ring, scan.ring)
    # dropout: missing points appear as column gaps rather than closing up the ring
    keep = np.ones(len(scan), dtype=bool)
    keep[(scan.ring == 8) & (scan.column >= 100) & (scan.column < 110)] = False
    dropped = bare.select(keep)
    cols = estimate_columns(dropped.points, estimate_rings(dropped.points))
    ring8 = np.sort(cols[scan.ring[keep] == 8])
    assert np.diff(ring8).max() == 11
    c = extract_features(dropped).curvature[scan.ring[keep] == 8]
    assert np.isnan(c).sum() == 10 + 10  # two ring ends + both sides of the hole, 5 each


def test_unusable_points() -> None:
    scan = room_scan()
    pts = scan.points.copy()
    pts[100] = np.nan
    feats = extract_features(PointCloudScan(pts, ring=scan.ring, column=scan.column))
    assert feats.labels[100] == LABEL_UNDEFINED
    # the NaN point is a one-column hole, bridged: its neighbours keep a defined curvature
    assert np.isfinite(feats.curvature[[95, 99, 101, 105]]).all()
    assert estimate_rings(pts)[100] == -1 and estimate_columns(pts, estimate_rings(pts))[100] == -1
