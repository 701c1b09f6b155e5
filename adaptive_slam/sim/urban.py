"""An urban world along a recorded trajectory, as one Open3D triangle mesh and ray-casting scene.

``UrbanWorld.build(positions, seed)`` lays streets along the path of the sensor positions (N, 3)
(e.g. a KITTI ground truth in the LiDAR frame): the path is cut into stretches of 40–120 m and
each side of a stretch is, at random, a row of **buildings** set back 8–14 m from the path (boxes
8–30 m long, 8–16 m deep, 6–22 m high, facades ±1.5 m out of line, with gaps and 0–3 porches /
bays / shop fronts each), a **wall** (1.2–3 m high, 6–9 m off), a row of **trees** (trunk and
crown, 5.5–8 m off, as in a park) or **open** (nothing: the degenerate stretches a LiDAR odometry
has to survive). Built-up stretches also get parked **cars** along the kerbs (3.2–4.2 m off) and
sidewalk **furniture** (street trees, bins, benches, shelters, 5–6.5 m off), and **poles** (street
lights, signs) stand every 15–30 m. Nothing is placed
closer to any point of the whole path than its class's clearance, so the driven path — including
where it crosses itself at junctions and revisits — stays free. The **ground** is a height field
that follows the path: ``sensor_height_m`` below the nearby path heights (inverse-distance
weights of the nearest path samples), with 1 cm roughness, out to ``ground_margin_m`` from the
path. Everything is deterministic from ``seed``.

Meshes: each object class is an Open3D primitive (``create_box``, ``create_cylinder``,
``create_sphere``) built once as a template and instanced with numpy (scale, yaw, translation),
so thousands of objects cost one array operation; the union goes into one
``open3d.t.geometry.RaycastingScene`` for ``sim.lidar3d.cast_scan``. Frames: world z up, metres.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree

from adaptive_slam.errors import ConfigError

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

#: Stretch kinds on one side of the street, and their probabilities.
SIDE_KINDS = ("buildings", "wall", "trees", "open")


@dataclass(frozen=True)
class UrbanConfig:
    """Knobs of the urban world (metres). ``kind_weights`` the relative frequency of each of
    ``SIDE_KINDS``; ``car_probability`` the chance that a built-up stretch has parked cars."""

    sensor_height_m: float = 1.73  # KITTI's Velodyne above the road
    stretch_m: tuple[float, float] = (40.0, 120.0)
    kind_weights: tuple[float, float, float, float] = (0.55, 0.1, 0.15, 0.2)
    building_setback_m: tuple[float, float] = (8.0, 14.0)
    building_length_m: tuple[float, float] = (8.0, 30.0)
    building_depth_m: tuple[float, float] = (8.0, 16.0)
    building_height_m: tuple[float, float] = (6.0, 22.0)
    building_gap_m: tuple[float, float] = (0.5, 10.0)
    car_probability: float = 0.6
    pole_spacing_m: tuple[float, float] = (15.0, 30.0)
    street_tree_probability: float = 0.5
    ground_resolution_m: float = 2.0
    ground_margin_m: float = 110.0
    ground_roughness_m: float = 0.01

    def validate(self) -> None:
        """Raise ``ConfigError`` naming the first invalid field."""
        for key, value in vars(self).items():
            values = value if isinstance(value, tuple) else (value,)
            if not all(np.isfinite(v) and v >= 0 for v in values):
                raise ConfigError(f"urban.{key} must hold finite numbers >= 0, got {value!r}")
            if isinstance(value, tuple) and len(value) == 2 and value[0] > value[1]:
                raise ConfigError(f"urban.{key}: low {value[0]} > high {value[1]}")
        if self.ground_resolution_m <= 0 or sum(self.kind_weights) <= 0:
            raise ConfigError("urban.ground_resolution_m and kind_weights must be positive")


#: Per class: the clearance [m] every footprint point keeps from the path.
_CLEARANCE_M = {
    "building": 6.0,
    "facade": 4.5,
    "wall": 4.5,
    "tree": 3.5,
    "car": 2.3,
    "pole": 2.5,
    "furniture": 3.0,
}


@dataclass
class _Objects:
    """Instances of one template: scale (K, 3), yaw (K,), translation (K, 3) of its base centre."""

    scale: list[list[float]] = field(default_factory=list)
    yaw: list[float] = field(default_factory=list)
    base: list[list[float]] = field(default_factory=list)

    def add(self, scale: list[float], yaw: float, base: list[float]) -> None:
        self.scale.append(scale)
        self.yaw.append(yaw)
        self.base.append(base)


@lru_cache(maxsize=4)
def _template(kind: str) -> tuple[FloatArray, IntArray]:
    """Unit template (vertices, triangles) with its base centre at the origin: a 1 × 1 × 1 box,
    a cylinder of radius 1 and height 1 (8 sides), a sphere of radius 1 (coarse)."""
    import open3d as o3d

    if kind == "box":
        mesh = o3d.geometry.TriangleMesh.create_box(1.0, 1.0, 1.0)
        mesh.translate((-0.5, -0.5, 0.0))
    elif kind == "cylinder":
        mesh = o3d.geometry.TriangleMesh.create_cylinder(radius=1.0, height=1.0, resolution=8)
        mesh.translate((0.0, 0.0, 0.5))
    elif kind == "sphere":
        mesh = o3d.geometry.TriangleMesh.create_sphere(radius=1.0, resolution=5)
    else:  # pragma: no cover - internal
        raise ValueError(kind)
    verts = np.asarray(mesh.vertices, dtype=np.float64).copy()
    tris = np.asarray(mesh.triangles, dtype=np.int64).copy()
    verts.setflags(write=False)
    tris.setflags(write=False)
    return verts, tris


def _instance(kind: str, objs: _Objects) -> tuple[FloatArray, IntArray]:
    """All instances of a template as one vertex and triangle list."""
    verts, tris = _template(kind)
    k = len(objs.yaw)
    if k == 0:
        return np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64)
    scale, yaw, base = np.asarray(objs.scale), np.asarray(objs.yaw), np.asarray(objs.base)
    v = verts[None] * scale[:, None, :]
    c, s = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
    x = c * v[..., 0] - s * v[..., 1]
    y = s * v[..., 0] + c * v[..., 1]
    out = np.stack([x, y, v[..., 2]], axis=-1) + base[:, None, :]
    offsets = (np.arange(k) * len(verts))[:, None, None]
    return out.reshape(-1, 3), (tris[None] + offsets).reshape(-1, 3)


class _Path:
    """The path resampled by arc length (1 m) with its heading and left normal; a KD-tree of
    its planar points for clearance checks and one of its 3D samples for ground heights."""

    def __init__(self, positions: FloatArray, step_m: float = 1.0) -> None:
        seg = np.linalg.norm(np.diff(positions[:, :2], axis=0), axis=1)
        s = np.concatenate([[0.0], np.cumsum(seg)])
        keep = np.concatenate([[True], np.diff(s) > 1e-6])
        s, pos = s[keep], positions[keep]
        self.length_m = float(s[-1])
        n = max(2, int(np.ceil(self.length_m / step_m)) + 1)
        self.s = np.linspace(0.0, self.length_m, n)
        self.xyz = np.column_stack([np.interp(self.s, s, pos[:, k]) for k in range(3)])
        tangent = np.gradient(self.xyz[:, :2], axis=0)
        norm = np.linalg.norm(tangent, axis=1, keepdims=True)
        tangent = tangent / np.where(norm > 0, norm, 1.0)
        self.heading = np.arctan2(tangent[:, 1], tangent[:, 0])
        self.normal = np.column_stack([-tangent[:, 1], tangent[:, 0]])
        self.tree = cKDTree(self.xyz[:, :2])

    def at(self, s: float) -> tuple[FloatArray, float, FloatArray, float]:
        """(xy, heading, left normal, path height) at arc length ``s``."""
        i = int(np.clip(np.rint(s / max(self.s[1], 1e-9)), 0, len(self.s) - 1))
        return self.xyz[i, :2], float(self.heading[i]), self.normal[i], float(self.xyz[i, 2])

    def clear(self, footprint: FloatArray, clearance_m: float) -> bool:
        """Whether every footprint point (M, 2) is at least ``clearance_m`` from the path."""
        d, _ = self.tree.query(footprint, k=1)
        return bool(np.min(d) >= clearance_m)


def _box_footprint(
    centre: FloatArray, yaw: float, length: float, width: float, step: float = 1.0
) -> FloatArray:
    """Points (M, 2) covering a rectangle's outline and inside at about ``step`` spacing."""
    u = np.linspace(-0.5 * length, 0.5 * length, max(2, int(np.ceil(length / step)) + 1))
    v = np.linspace(-0.5 * width, 0.5 * width, max(2, int(np.ceil(width / step)) + 1))
    uu, vv = np.meshgrid(u, v)
    c, s = np.cos(yaw), np.sin(yaw)
    return np.column_stack(
        [centre[0] + c * uu.ravel() - s * vv.ravel(), centre[1] + s * uu.ravel() + c * vv.ravel()]
    )


@dataclass(eq=False)
class UrbanWorld:
    """The world's triangle mesh (``vertices`` (V, 3), ``triangles`` (T, 3)), per-class object
    counts, and the Open3D ``scene`` to cast rays into. Build with ``UrbanWorld.build``."""

    vertices: FloatArray
    triangles: IntArray
    counts: dict[str, int]
    seed: int
    scene: Any = field(repr=False)

    @classmethod
    def build(
        cls, positions: ArrayLike, seed: int = 0, config: UrbanConfig | None = None
    ) -> UrbanWorld:
        """The world along sensor ``positions`` (N, 3) in the world frame (z up), from ``seed``."""
        cfg = config or UrbanConfig()
        cfg.validate()
        pos = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
        if len(pos) < 2 or not np.all(np.isfinite(pos)):
            raise ConfigError("an urban world needs at least 2 finite path positions")
        path = _Path(pos)
        rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x5EED]))
        ground_v, ground_t = _ground_mesh(path, cfg, rng)

        def ground_z(xy: FloatArray) -> float:
            return float(_ground_height(path, cfg, np.asarray(xy).reshape(1, 2))[0])

        boxes, cylinders, spheres = _Objects(), _Objects(), _Objects()
        counts = dict.fromkeys(
            ("building", "facade", "wall", "tree", "car", "pole", "furniture"), 0
        )
        weights = np.asarray(cfg.kind_weights) / np.sum(cfg.kind_weights)

        def uni(bounds: tuple[float, float]) -> float:
            return float(rng.uniform(*bounds))

        def place_box(
            cls_: str, s: float, side: float, off: float, ln: float, wd: float, ht: float
        ) -> None:
            xy, heading, normal, _ = path.at(s)
            centre = xy + side * off * normal
            if path.clear(_box_footprint(centre, heading, ln, wd), _CLEARANCE_M[cls_]):
                z0 = ground_z(centre)
                boxes.add([ln, wd, ht + 1.0], heading, [centre[0], centre[1], z0 - 1.0])
                counts[cls_] += 1

        def place_tree(s: float, side: float, off: float) -> None:
            xy, _, normal, _ = path.at(s)
            centre = xy + side * off * normal
            crown = uni((1.5, 3.0))
            if path.clear(centre[None] + crown * _RING, _CLEARANCE_M["tree"]):
                z0 = ground_z(centre)
                trunk = uni((2.0, 4.0))
                cylinders.add([0.2, 0.2, trunk + 0.5], 0.0, [centre[0], centre[1], z0 - 0.5])
                spheres.add(
                    [crown, crown, crown * uni((0.8, 1.3))],
                    0.0,
                    [centre[0], centre[1], z0 + trunk + crown * 0.8],
                )
                counts["tree"] += 1

        start = 0.0
        while start < path.length_m:
            end = min(path.length_m, start + uni(cfg.stretch_m))
            for side in (1.0, -1.0):
                kind = SIDE_KINDS[int(rng.choice(len(SIDE_KINDS), p=weights))]
                s = start + uni((0.0, 4.0))
                if kind == "buildings":
                    setback = uni(cfg.building_setback_m)
                    while s < end:
                        ln, dp = uni(cfg.building_length_m), uni(cfg.building_depth_m)
                        ht = uni(cfg.building_height_m)
                        off = setback + uni((-1.5, 1.5))  # facades do not line up exactly
                        place_box("building", s + 0.5 * ln, side, off + 0.5 * dp, ln, dp, ht)
                        # facade relief: porches, bay windows, stairs, shop fronts
                        for _ in range(int(rng.integers(0, 4))):
                            w, d = uni((1.0, 4.0)), uni((0.4, 1.5))
                            u = s + uni((0.5 * w, max(0.5 * w, ln - 0.5 * w)))
                            place_box(
                                "facade",
                                u,
                                side,
                                off - 0.5 * d + 0.05,
                                w,
                                d,
                                uni((2.5, min(ht, 8.0))),
                            )
                        s += ln + uni(cfg.building_gap_m)
                elif kind == "wall":
                    off, ht = uni((6.0, 9.0)), uni((1.2, 3.0))
                    while s < end:
                        place_box("wall", s + 2.5, side, off, 5.0, 0.3, ht)
                        s += 5.0
                elif kind == "trees":
                    while s < end:
                        place_tree(s, side, uni((5.5, 8.0)))
                        s += uni((6.0, 14.0))
                if kind in ("buildings", "wall"):
                    # the sidewalk: street trees, bins, benches, bus shelters, bollards
                    trees = rng.random() < cfg.street_tree_probability
                    s = start + uni((0.0, 8.0))
                    while s < end:
                        if trees and rng.random() < 0.6:
                            place_tree(s, side, uni((5.2, 6.5)))
                        else:
                            ln, wd = uni((0.4, 3.0)), uni((0.4, 1.5))
                            place_box(
                                "furniture", s, side, uni((5.0, 6.5)), ln, wd, uni((0.6, 2.5))
                            )
                        s += uni((6.0, 18.0))
                if kind in ("buildings", "wall") and rng.random() < cfg.car_probability:
                    s = start + uni((0.0, 6.0))
                    while s < end:
                        if rng.random() < 0.7:
                            ln = uni((3.8, 5.0))
                            place_box(
                                "car",
                                s,
                                side,
                                uni((3.2, 4.2)),
                                ln,
                                uni((1.7, 1.95)),
                                uni((1.4, 1.9)),
                            )
                        s += uni((5.5, 9.0))
            # poles along the stretch, alternating sides
            s = start + uni((0.0, cfg.pole_spacing_m[0]))
            while s < end:
                side = 1.0 if rng.random() < 0.5 else -1.0
                xy, _, normal, _ = path.at(s)
                centre = xy + side * uni((4.5, 6.0)) * normal
                if path.clear(centre[None], _CLEARANCE_M["pole"]):
                    z0 = ground_z(centre)
                    r = uni((0.08, 0.2))
                    cylinders.add(
                        [r, r, uni((4.0, 9.0)) + 0.5], 0.0, [centre[0], centre[1], z0 - 0.5]
                    )
                    counts["pole"] += 1
                s += uni(cfg.pole_spacing_m)
            start = end

        parts = [
            (ground_v, ground_t),
            _instance("box", boxes),
            _instance("cylinder", cylinders),
            _instance("sphere", spheres),
        ]
        verts: list[FloatArray] = []
        tris: list[IntArray] = []
        offset = 0
        for v, t in parts:
            verts.append(v)
            tris.append(t + offset)
            offset += len(v)
        vertices, triangles = np.concatenate(verts), np.concatenate(tris)
        return cls(vertices, triangles, counts, int(seed), _scene(vertices, triangles))

    def mesh(self) -> Any:
        """The world as an Open3D legacy ``TriangleMesh`` (e.g. to write a ``.ply`` and look)."""
        import open3d as o3d

        return o3d.geometry.TriangleMesh(
            o3d.utility.Vector3dVector(self.vertices), o3d.utility.Vector3iVector(self.triangles)
        )


#: Eight points on the unit circle: a crown's footprint.
_RING = np.column_stack([np.cos(np.arange(8) * np.pi / 4), np.sin(np.arange(8) * np.pi / 4)])


def _ground_height(path: _Path, cfg: UrbanConfig, xy: FloatArray) -> FloatArray:
    """Ground height at points (M, 2): ``sensor_height_m`` below the inverse-distance-weighted
    heights of the 8 nearest path samples."""
    k = min(8, len(path.s))
    d, idx = path.tree.query(xy, k=k)
    d, idx = d.reshape(len(xy), k), idx.reshape(len(xy), k)
    w = 1.0 / (d + 1.0) ** 2
    z = np.sum(w * path.xyz[idx, 2], axis=1) / np.sum(w, axis=1)
    return np.asarray(z - cfg.sensor_height_m)


def _ground_mesh(
    path: _Path, cfg: UrbanConfig, rng: np.random.Generator
) -> tuple[FloatArray, IntArray]:
    """A regular height-field grid over the path's bounding box plus the margin, keeping the
    cells within the margin of the path."""
    res, margin = cfg.ground_resolution_m, cfg.ground_margin_m
    lo = path.xyz[:, :2].min(axis=0) - margin
    hi = path.xyz[:, :2].max(axis=0) + margin
    nx = int(np.ceil((hi[0] - lo[0]) / res)) + 1
    ny = int(np.ceil((hi[1] - lo[1]) / res)) + 1
    gx, gy = np.meshgrid(lo[0] + res * np.arange(nx), lo[1] + res * np.arange(ny), indexing="ij")
    xy = np.column_stack([gx.ravel(), gy.ravel()])
    dist, _ = path.tree.query(xy, k=1)
    z = _ground_height(path, cfg, xy)
    if cfg.ground_roughness_m > 0:
        z = z + cfg.ground_roughness_m * rng.standard_normal(len(z))
    verts = np.column_stack([xy, z])
    i, j = np.meshgrid(np.arange(nx - 1), np.arange(ny - 1), indexing="ij")
    a = (i * ny + j).ravel()
    b, c, d = a + ny, a + ny + 1, a + 1
    near = dist <= margin + res
    keep = near[a] | near[b] | near[c] | near[d]
    a, b, c, d = a[keep], b[keep], c[keep], d[keep]
    # counter-clockwise seen from above: normals up
    tris = np.concatenate([np.column_stack([a, b, c]), np.column_stack([a, c, d])])
    return verts, tris.astype(np.int64)


def _scene(vertices: FloatArray, triangles: IntArray) -> Any:
    """An Open3D ``RaycastingScene`` of the mesh, its BVH built now (not on the first scan)."""
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.core.Tensor.from_numpy(np.ascontiguousarray(vertices, dtype=np.float32)),
        o3d.core.Tensor.from_numpy(np.ascontiguousarray(triangles, dtype=np.uint32)),
    )
    probe = np.array([[0.0, 0.0, 0.0, 0.0, 0.0, 1.0]], dtype=np.float32)
    scene.cast_rays(o3d.core.Tensor.from_numpy(probe))
    return scene
