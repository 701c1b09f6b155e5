"""The triangle meshes of a race-track world: vectorised box, cylinder and cone primitives and the
ground, wall and structure meshes of a layout (outward-facing triangle winding)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from adaptive_slam.sim.track import _MIN_TRACK_POINTS, Track
from adaptive_slam.sim.world_config import WorldConfig
from adaptive_slam.sim.world_layout import _EMBED_M, _Layout, _Undulation, _WallPiece

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

# --------------------------------------------------------------------------------------------------
# Mesh primitives (vectorised; outward-facing triangle winding)
# --------------------------------------------------------------------------------------------------

_BOX_TRIS = np.array(
    [
        [0, 2, 1],
        [0, 3, 2],  # bottom
        [4, 5, 6],
        [4, 6, 7],  # top
        [0, 1, 5],
        [0, 5, 4],
        [1, 2, 6],
        [1, 6, 5],
        [2, 3, 7],
        [2, 7, 6],
        [3, 0, 4],
        [3, 4, 7],  # sides
    ],
    dtype=np.int64,
)
_N_SIDES = 8  # facets of cylinders and cones: thin poles need no more for a LiDAR


def _stack_meshes(verts: FloatArray, tris: IntArray) -> tuple[FloatArray, IntArray]:
    """Flatten K copies (K, V, 3) / (T, 3) of a template into one vertex and triangle list."""
    k, nv = verts.shape[:2]
    offsets = (np.arange(k) * nv)[:, None, None]
    return verts.reshape(-1, 3), (tris[None] + offsets).reshape(-1, 3)


def _box_mesh(boxes: FloatArray) -> tuple[FloatArray, IntArray]:
    """Closed boxes (K, 7) [cx, cy, z0, z1, yaw, half_length, half_width] → vertices, triangles."""
    cx, cy, z0, z1, yaw, hl, hw = boxes.T
    sx = np.array([-1.0, 1.0, 1.0, -1.0])
    sy = np.array([-1.0, -1.0, 1.0, 1.0])
    c, s = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
    lx, ly = sx[None] * hl[:, None], sy[None] * hw[:, None]
    x = cx[:, None] + c * lx - s * ly
    y = cy[:, None] + s * lx + c * ly
    verts = np.empty((len(boxes), 8, 3))
    verts[:, :4, 0], verts[:, 4:, 0] = x, x
    verts[:, :4, 1], verts[:, 4:, 1] = y, y
    verts[:, :4, 2], verts[:, 4:, 2] = z0[:, None], z1[:, None]
    return _stack_meshes(verts, _BOX_TRIS)


def _ring_template(n: int, apex: bool) -> IntArray:
    """Triangles of a cylinder (two rings + cap centres) or a cone (ring + apex + base centre)."""
    m = np.arange(n)
    m1 = (m + 1) % n
    if apex:
        sides = np.stack([m, m1, np.full(n, n)], axis=1)
        base = np.stack([np.full(n, n + 1), m1, m], axis=1)
        return np.concatenate([sides, base])
    sides = np.concatenate(
        [np.stack([m, m1, n + m1], axis=1), np.stack([m, n + m1, n + m], axis=1)]
    )
    top = np.stack([np.full(n, 2 * n), n + m, n + m1], axis=1)
    bottom = np.stack([np.full(n, 2 * n + 1), m1, m], axis=1)
    return np.concatenate([sides, top, bottom])


def _cylinder_mesh(cyl: FloatArray) -> tuple[FloatArray, IntArray]:
    """Closed cylinders (K, 5) [cx, cy, z0, z1, radius] → vertices, triangles."""
    n = _N_SIDES
    ang = 2.0 * np.pi * np.arange(n) / n
    cx, cy, z0, z1, r = cyl.T
    verts = np.empty((len(cyl), 2 * n + 2, 3))
    rx = cx[:, None] + r[:, None] * np.cos(ang)[None]
    ry = cy[:, None] + r[:, None] * np.sin(ang)[None]
    verts[:, :n, 0], verts[:, n : 2 * n, 0] = rx, rx
    verts[:, :n, 1], verts[:, n : 2 * n, 1] = ry, ry
    verts[:, :n, 2], verts[:, n : 2 * n, 2] = z0[:, None], z1[:, None]
    verts[:, 2 * n] = np.column_stack([cx, cy, z1])
    verts[:, 2 * n + 1] = np.column_stack([cx, cy, z0])
    return _stack_meshes(verts, _ring_template(n, apex=False))


def _cone_mesh(cones: FloatArray) -> tuple[FloatArray, IntArray]:
    """Closed cones (K, 5) [cx, cy, z_base, z_apex, base_radius] → vertices, triangles."""
    n = _N_SIDES
    ang = 2.0 * np.pi * np.arange(n) / n
    cx, cy, z0, z1, r = cones.T
    verts = np.empty((len(cones), n + 2, 3))
    verts[:, :n, 0] = cx[:, None] + r[:, None] * np.cos(ang)[None]
    verts[:, :n, 1] = cy[:, None] + r[:, None] * np.sin(ang)[None]
    verts[:, :n, 2] = z0[:, None]
    verts[:, n] = np.column_stack([cx, cy, z1])
    verts[:, n + 1] = np.column_stack([cx, cy, z0])
    return _stack_meshes(verts, _ring_template(n, apex=True))


# --------------------------------------------------------------------------------------------------
# Meshing
# --------------------------------------------------------------------------------------------------


def _circular_mean(x: FloatArray, window: int) -> FloatArray:
    """Moving average of a periodic sequence over ``window`` samples (odd, ≥ 1)."""
    if window <= 1:
        return x
    pad = window // 2
    ext = np.concatenate([x[-pad:], x, x[:pad]])
    c = np.cumsum(np.concatenate([[0.0], ext]))
    return np.asarray((c[window:] - c[:-window]) / window)


def _ground_mesh(
    track: Track, cfg: WorldConfig, und: _Undulation, rng: np.random.Generator
) -> tuple[FloatArray, IntArray]:
    """The ground height field on the curvilinear grid: vertices (S·W, 3), triangles (T, 3)."""
    from scipy.ndimage import minimum_filter1d

    res = cfg.ground_resolution_m
    n_st = max(_MIN_TRACK_POINTS, int(round(track.length_m / res)))
    ds = track.length_m / n_st
    s = np.arange(n_st) * ds
    xy, tan, normal = track.frame_at(s)
    wr, wl = track.widths_at(s)
    ext_l, ext_r = wl + cfg.runoff_width_m, wr + cfg.runoff_width_m
    # Inside a bend the normals of neighbouring stations cross at the curvature radius; clip the
    # run-off there (over a window as wide as the run-off) so the grid does not fold over.
    heading = np.unwrap(np.arctan2(tan[:, 1], tan[:, 0]))
    turn = np.diff(heading, append=heading[0])
    turn = (turn + np.pi) % (2.0 * np.pi) - np.pi  # the seam step wraps by a multiple of 2π
    kappa = _circular_mean(turn / ds, 2 * int(10.0 / ds) + 1)
    with np.errstate(divide="ignore"):
        radius = np.where(np.abs(kappa) > 1e-9, cfg.inner_clip_fraction / np.abs(kappa), np.inf)
    win = 2 * int(np.ceil(cfg.runoff_width_m / ds)) + 1
    lim_l = minimum_filter1d(np.where(kappa > 0, radius, np.inf), min(win, n_st), mode="wrap")
    lim_r = minimum_filter1d(np.where(kappa < 0, radius, np.inf), min(win, n_st), mode="wrap")
    ext_l = np.maximum(np.minimum(ext_l, lim_l), wl + 1.0)
    ext_r = np.maximum(np.minimum(ext_r, lim_r), wr + 1.0)
    n_l = max(1, int(np.ceil(float(ext_l.max()) / res)))
    n_r = max(1, int(np.ceil(float(ext_r.max()) / res)))
    frac_r = np.arange(n_r, 0, -1) / n_r  # right edge → centre (exclusive)
    frac_l = np.arange(0, n_l + 1) / n_l  # centre → left edge
    u = np.concatenate(
        [-ext_r[:, None] * frac_r[None, :], ext_l[:, None] * frac_l[None, :]], axis=1
    )  # (S, W) lateral offsets, increasing to the left
    n_w = u.shape[1]
    verts = np.empty((n_st, n_w, 3))
    verts[..., :2] = xy[:, None, :] + u[..., None] * normal[:, None, :]
    flat = verts.reshape(-1, 3)
    flat[:, 2] = und.height(flat[:, :2])
    if cfg.ground_roughness_m > 0:
        flat[:, 2] += cfg.ground_roughness_m * rng.standard_normal(len(flat))
    # Quads between station i and i+1 (the seam joins the last station to the first), wound
    # counter-clockwise seen from above (forward × left = up).
    i = np.arange(n_st)[:, None]
    j = np.arange(n_w - 1)[None, :]
    a = i * n_w + j
    b = ((i + 1) % n_st) * n_w + j
    tris = np.concatenate(
        [np.stack([a, b, b + 1], axis=-1), np.stack([a, b + 1, a + 1], axis=-1)]
    ).reshape(-1, 3)
    return flat, tris.astype(np.int64)


def _wall_mesh(
    track: Track, cfg: WorldConfig, und: _Undulation, piece: _WallPiece, shift_m: float
) -> tuple[FloatArray, IntArray]:
    """A barrier ribbon: inner face, top and back face between valid stations, with end caps."""
    xy, _, normal = track.frame_at(piece.s)
    wr, wl = track.widths_at(piece.s)
    side = piece.side
    face = side * (np.where(side > 0, wl, wr) + piece.gap_m + shift_m)
    back = face + side * cfg.wall_thickness_m
    p_face = xy + face[:, None] * normal
    p_back = xy + back[:, None] * normal
    zf, zb = und.height(p_face), und.height(p_back)
    n = len(piece.s)
    v = np.empty((n, 4, 3))
    v[:, 0, :2], v[:, 0, 2] = p_face, zf - _EMBED_M
    v[:, 1, :2], v[:, 1, 2] = p_face, zf + cfg.wall_height_m
    v[:, 2, :2], v[:, 2, 2] = p_back, zb + cfg.wall_height_m
    v[:, 3, :2], v[:, 3, 2] = p_back, zb - _EMBED_M
    ok = piece.valid
    seg = np.flatnonzero(ok[:-1] & ok[1:])
    tris: list[IntArray] = []
    for p in range(3):  # profile edges: face (0→1), top (1→2), back (2→3)
        a, b = seg * 4 + p, (seg + 1) * 4 + p
        tris.append(np.stack([a, b, b + 1], axis=1))
        tris.append(np.stack([a, b + 1, a + 1], axis=1))
    prev_ok = np.concatenate([[False], ok[:-1]])
    next_ok = np.concatenate([ok[1:], [False]])
    for idx, start in (
        (np.flatnonzero(ok & ~prev_ok), True),
        (np.flatnonzero(ok & ~next_ok), False),
    ):
        base = idx * 4
        if start:
            cap = [np.stack([base, base + 1, base + 2], 1), np.stack([base, base + 2, base + 3], 1)]
        else:
            cap = [np.stack([base, base + 2, base + 1], 1), np.stack([base, base + 3, base + 2], 1)]
        tris.extend(cap)
    t = np.concatenate(tris).reshape(-1, 3)
    if side < 0:  # the right-hand wall is the mirror image: flip windings to keep them outward
        t = t[:, ::-1]
    return v.reshape(-1, 3), t


def _structure_mesh(
    layout: _Layout, shifts: FloatArray
) -> tuple[FloatArray, IntArray, NDArray[np.uint8]]:
    """Mesh of all boxes, cylinders and cones, each group moved by ``shifts`` (G, 2) metres."""
    verts, tris, labels = [], [], []
    offset = 0
    for params, group, label, mesher, per in (
        (layout.boxes, layout.box_group, layout.box_label, _box_mesh, 12),
        (layout.cylinders, layout.cyl_group, layout.cyl_label, _cylinder_mesh, 4 * _N_SIDES),
        (layout.cones, layout.cone_group, layout.cone_label, _cone_mesh, 2 * _N_SIDES),
    ):
        if len(params) == 0:
            continue
        moved = params.copy()
        moved[:, :2] += shifts[group]
        v, t = mesher(moved)
        verts.append(v)
        tris.append(t + offset)
        labels.append(np.repeat(label, per).astype(np.uint8))
        offset += len(v)
    if not verts:
        return np.zeros((0, 3)), np.zeros((0, 3), np.int64), np.zeros(0, np.uint8)
    return np.concatenate(verts), np.concatenate(tris), np.concatenate(labels)
