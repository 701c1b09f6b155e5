"""A simulated 2D indoor world and an RPLIDAR-A1-like laser scanner, deterministic from a seed.

The world is a set of wall segments in metres (``World2D``). Rays are cast with Open3D's
``RaycastingScene``: every segment is extruded into a vertical quad (two triangles, z from −1 to
+1 m) and the rays run in the z = 0 plane, so a ray's hit distance is the planar range. Two builders
give the project's scenes: ``make_room`` (a 6 m × 5 m laboratory with furniture, pillars and a door
gap, used for the AGV paper's A/B scan-matching experiment, ``simulate_ab_pair``) and
``make_room_and_hallway`` (the same laboratory inside a block of rooms, wrapped by a 2 m wide
rectangular hallway ring of 40 m centre line with alcoves, door recesses and pillars). Each world
carries a closed route; ``simulate_run`` drives the sensor along it (straight lines joined by
circular arcs, heading tangent to the path) and records ground truth and drifting wheel odometry.

Defaults of ``simulate_run`` (``speed_mps=0.3``, ``scan_rate_hz=2.5``, routes with 1 m turn radius):
consecutive scans are 0.12 m apart along the path and at most 0.12 rad (6.9°) apart in heading; one
loop of the default ``make_room_and_hallway`` world is about 37.4 m, i.e. about 312 scans, and one
loop of ``make_room`` about 12.3 m (about 103 scans). The run's last pose lies within one step of
its first.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from adaptive_slam.datasets.scan import LaserScan
from adaptive_slam.geometry import se2
from adaptive_slam.geometry.trajectory import Trajectory2D

FloatArray = NDArray[np.float64]

#: The AGV paper's displacement of pose B in pose A's frame: x = 9.5 cm, y = 55.5 cm, θ = 30°.
AB_DISPLACEMENT: tuple[float, float, float] = (0.095, 0.555, float(np.deg2rad(30.0)))


# --------------------------------------------------------------------------------------------------
# Geometry helpers
# --------------------------------------------------------------------------------------------------


def polyline_segments(points: ArrayLike, closed: bool = False) -> FloatArray:
    """Wall segments (K, 2, 2) joining consecutive points of a polyline (P, 2) in metres.

    With ``closed`` the last point is joined back to the first; zero-length pieces are dropped.
    """
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    if closed:
        pts = np.vstack([pts, pts[:1]])
    segs = np.stack([pts[:-1], pts[1:]], axis=1)
    keep = np.linalg.norm(segs[:, 1] - segs[:, 0], axis=1) > 1e-12
    return np.asarray(segs[keep], dtype=float)


def box_segments(xmin: float, ymin: float, xmax: float, ymax: float) -> FloatArray:
    """The four wall segments (4, 2, 2) of an axis-aligned box, in metres."""
    corners = [(xmin, ymin), (xmax, ymin), (xmax, ymax), (xmin, ymax)]
    return polyline_segments(corners, closed=True)


def _wall_with_gaps(
    start: ArrayLike, end: ArrayLike, gaps: list[tuple[float, float]]
) -> FloatArray:
    """Segments of the straight wall start→end with openings at the given (from, to) distances."""
    a, b = np.asarray(start, dtype=float), np.asarray(end, dtype=float)
    length = float(np.linalg.norm(b - a))
    u = (b - a) / length
    cuts = [0.0]
    for lo, hi in sorted(gaps):
        cuts += [lo, hi]
    cuts.append(length)
    pieces = [
        [a + u * cuts[i], a + u * cuts[i + 1]]
        for i in range(0, len(cuts), 2)
        if cuts[i + 1] - cuts[i] > 1e-9
    ]
    return np.asarray(pieces, dtype=float).reshape(-1, 2, 2)


def _wall_with_features(
    start: ArrayLike,
    end: ArrayLike,
    features: list[tuple[float, float, float]],
) -> FloatArray:
    """Segments of the wall start→end with rectangular notches (from, to, depth) along it.

    ``depth`` > 0 pushes the notch to the right of the direction start→end (a recess when the free
    space lies to the left), ``depth`` < 0 makes it protrude to the left (a pilaster); depth 0 is a
    plain opening.
    """
    a, b = np.asarray(start, dtype=float), np.asarray(end, dtype=float)
    length = float(np.linalg.norm(b - a))
    u = (b - a) / length
    right = np.array([u[1], -u[0]])
    points: list[FloatArray] = [a]
    segs: list[FloatArray] = []
    for lo, hi, depth in sorted(features):
        p_lo, p_hi = a + u * lo, a + u * hi
        if depth == 0.0:
            points.append(p_lo)
            segs.append(polyline_segments(points))
            points = [p_hi]
            continue
        points += [p_lo, p_lo + right * depth, p_hi + right * depth, p_hi]
    points.append(b)
    segs.append(polyline_segments(points))
    return np.concatenate(segs, axis=0)


def _point_segment_distance(points: FloatArray, segments: FloatArray) -> FloatArray:
    """Distances (N, M) from points (N, 2) to segments (M, 2, 2)."""
    a = segments[None, :, 0, :]
    d = segments[None, :, 1, :] - a
    p = points[:, None, :]
    denom = np.maximum(np.sum(d * d, axis=-1), 1e-18)
    t = np.clip(np.sum((p - a) * d, axis=-1) / denom, 0.0, 1.0)
    closest = a + t[..., None] * d
    return np.asarray(np.linalg.norm(p - closest, axis=-1))


# --------------------------------------------------------------------------------------------------
# World
# --------------------------------------------------------------------------------------------------


@dataclass(eq=False)
class World2D:
    """A planar world of wall segments, with a cached Open3D ray-casting scene.

    ``segments`` (M, 2, 2): segment ``i`` runs from ``segments[i, 0]`` to ``segments[i, 1]`` (x, y
    in metres). ``route`` is an optional closed polyline (K, 2) of waypoints that ``simulate_run``
    follows by default, with its corners rounded to ``route_turn_radius_m``; ``name`` labels the
    world in scan sources. The ray-casting scene is built on first use and kept with the object
    (it is dropped when the world is pickled and rebuilt on demand).
    """

    segments: FloatArray
    name: str = "world"
    route: FloatArray | None = None
    route_turn_radius_m: float = 1.0
    _scene: Any = field(default=None, init=False, repr=False, compare=False)
    _normals: FloatArray | None = field(default=None, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        self.segments = np.asarray(self.segments, dtype=float).reshape(-1, 2, 2)
        if len(self.segments) == 0:
            raise ValueError("a world needs at least one wall segment")
        if not np.all(np.isfinite(self.segments)):
            raise ValueError("wall segments must be finite")
        if self.route is not None:
            self.route = np.asarray(self.route, dtype=float).reshape(-1, 2)

    def __getstate__(self) -> dict[str, Any]:
        state = dict(self.__dict__)
        state["_scene"] = None
        return state

    def bounds(self) -> tuple[float, float, float, float]:
        """Axis-aligned extent of all walls as ``(xmin, ymin, xmax, ymax)`` in metres."""
        pts = self.segments.reshape(-1, 2)
        xmin, ymin = pts.min(axis=0)
        xmax, ymax = pts.max(axis=0)
        return float(xmin), float(ymin), float(xmax), float(ymax)

    @property
    def normals(self) -> FloatArray:
        """Unit normals (M, 2) of the segments (left of the direction start→end)."""
        if self._normals is None:
            d = self.segments[:, 1] - self.segments[:, 0]
            n = np.column_stack([-d[:, 1], d[:, 0]])
            self._normals = n / np.linalg.norm(n, axis=1, keepdims=True)
        return self._normals

    @property
    def scene(self) -> Any:
        """The Open3D ``RaycastingScene`` of the walls (built once, then cached)."""
        if self._scene is None:
            import open3d as o3d

            segs = self.segments.astype(np.float32)
            m = len(segs)
            verts = np.zeros((4 * m, 3), dtype=np.float32)
            verts[0::4, :2], verts[0::4, 2] = segs[:, 0], -1.0
            verts[1::4, :2], verts[1::4, 2] = segs[:, 1], -1.0
            verts[2::4, :2], verts[2::4, 2] = segs[:, 1], 1.0
            verts[3::4, :2], verts[3::4, 2] = segs[:, 0], 1.0
            base = np.arange(m, dtype=np.uint32) * 4
            # Triangles 2i and 2i+1 belong to segment i, so primitive_id // 2 is the segment index.
            tris = np.empty((2 * m, 3), dtype=np.uint32)
            tris[0::2] = np.stack([base, base + 1, base + 2], axis=1)
            tris[1::2] = np.stack([base, base + 2, base + 3], axis=1)
            scene = o3d.t.geometry.RaycastingScene()
            scene.add_triangles(o3d.core.Tensor.from_numpy(verts), o3d.core.Tensor.from_numpy(tris))
            self._scene = scene
        return self._scene

    def cast(
        self, origins: ArrayLike, directions: ArrayLike
    ) -> tuple[FloatArray, NDArray[np.int64]]:
        """Cast planar rays; returns hit distances (N,) in metres (inf = no hit) and segment ids.

        ``origins`` (N, 2) or (2,) in metres, ``directions`` (N, 2) unit vectors. Segment ids (N,)
        are −1 where nothing is hit.
        """
        import open3d as o3d

        d = np.asarray(directions, dtype=float).reshape(-1, 2)
        n = len(d)
        rays = np.zeros((n, 6), dtype=np.float32)
        rays[:, :2] = np.asarray(origins, dtype=float).reshape(-1, 2)
        rays[:, 3:5] = d
        out = self.scene.cast_rays(o3d.core.Tensor.from_numpy(rays))
        t_hit = out["t_hit"].numpy().astype(np.float64)
        prim = out["primitive_ids"].numpy().astype(np.int64)
        hit = np.isfinite(t_hit)
        seg = np.where(hit, prim // 2, -1)
        return t_hit, seg

    def clearance(self, points: ArrayLike) -> FloatArray:
        """Distance (N,) in metres from each point (N, 2) to the nearest wall."""
        pts = np.asarray(points, dtype=float).reshape(-1, 2)
        return np.asarray(_point_segment_distance(pts, self.segments).min(axis=1))


def _lab_segments(rng: np.random.Generator, doors: str) -> FloatArray:
    """The 6 m × 5 m laboratory (x 0–6, y 0–5) with furniture; ``doors`` picks the wall gaps.

    ``doors`` contains ``"S"`` for the 1 m door in the south wall (x 4–5) and/or ``"W"`` for the
    1 m door in the west wall (y 3–4). Furniture positions are jittered by up to ±0.1 m.
    """

    def j(scale: float = 0.1) -> float:
        return float(rng.uniform(-scale, scale))

    south_gaps = [(4.0, 5.0)] if "S" in doors else []
    west_gaps = [(1.0, 2.0)] if "W" in doors else []  # measured from (0, 5) going south: y 4 → 3
    walls = [
        _wall_with_gaps((0.0, 0.0), (6.0, 0.0), south_gaps),
        _wall_with_gaps((6.0, 0.0), (6.0, 5.0), []),
        _wall_with_gaps((6.0, 5.0), (0.0, 5.0), []),
        _wall_with_gaps((0.0, 5.0), (0.0, 0.0), west_gaps),
    ]
    tx, ty = j(), j()
    cx, cy = j(), j()
    px, py = j(), j()
    sx = j()
    bx, by = j(0.05), j(0.05)
    furniture = [
        box_segments(1.8 + tx, 1.3 + ty, 3.2 + tx, 2.3 + ty),  # central lab table
        box_segments(5.5, 1.5 + cy, 6.0, 3.0 + cy + cx),  # cabinet against the east wall
        box_segments(1.0 + px, 4.2 + py, 1.4 + px, 4.6 + py),  # pillar
        box_segments(3.0 + sx, 4.6, 5.0 + sx, 5.0),  # shelf along the north wall
        box_segments(5.2 + bx, 0.3 + by, 5.6 + bx, 0.7 + by),  # small box / bin near the door
    ]
    return np.concatenate(walls + furniture, axis=0)


def make_room(seed: int = 0) -> World2D:
    """A 6 m × 5 m laboratory room (x 0–6 m, y 0–5 m) with a door gap and furniture.

    The room holds a central table, a cabinet, a pillar, a wall shelf and a small box (positions
    jittered by ≤ 0.1 m from ``seed``), and a 1 m door gap in the south wall (x 4–5 m), so a scan
    from anywhere inside is well constrained in x, y and heading. Its route is a rounded rectangle
    around the table (about 12.3 m).
    """
    rng = np.random.default_rng(seed)
    segs = _lab_segments(rng, doors="S")
    route = np.array([[0.7, 2.0], [0.7, 0.5], [4.6, 0.5], [4.6, 3.6], [0.7, 3.6]])
    return World2D(segs, name=f"room(seed={seed})", route=route, route_turn_radius_m=1.0)


def make_room_and_hallway(seed: int = 0) -> World2D:
    """The laboratory inside a block of rooms, wrapped by a 2 m wide rectangular hallway ring.

    Layout (metres): the block of rooms spans x 0–10, y 0–6, the laboratory its corner x 0–6, y 0–5
    (doors to the hallway in its south wall at x 4–5 and its west wall at y 3–4); the hallway ring
    lies between the block and the outer walls x −2–12, y −2–8 (centre line 40 m). The hallway walls
    carry alcoves (0.5 m deep), door recesses (0.15 m) and wall pillars (0.3 m), placed with a
    ±0.3 m seeded jitter, so that ICP is constrained along every corridor. The route starts in the
    laboratory heading north, leaves by the west door, goes clockwise round the ring and re-enters
    by the south door, closing a loop of about 37.4 m.
    """
    rng = np.random.default_rng(seed)
    lab = _lab_segments(rng, doors="SW")

    def j(scale: float = 0.3) -> float:
        return float(rng.uniform(-scale, scale))

    # Block walls not already part of the laboratory, each walked with the hallway on its left, so
    # a door recess (depth > 0) goes into the block. South wall east of the lab (x 10 → 6, y = 0):
    d1 = 7.0 + j()
    block = [_wall_with_features((10.0, 0.0), (6.0, 0.0), [(10.0 - d1 - 1.0, 10.0 - d1, 0.15)])]
    # East wall (x = 10, y 6 → 0), door recess at y ≈ 2.5–3.5.
    d2 = 2.5 + j()
    block.append(_wall_with_features((10.0, 6.0), (10.0, 0.0), [(6.0 - d2 - 1.0, 6.0 - d2, 0.15)]))
    # North wall (y = 6, x 0 → 10), door recesses at x ≈ 2–3 and x ≈ 6.8–7.8.
    d3, d4 = 2.0 + j(), 6.8 + j()
    block.append(
        _wall_with_features((0.0, 6.0), (10.0, 6.0), [(d3, d3 + 1.0, 0.15), (d4, d4 + 1.0, 0.15)])
    )
    # West wall above the lab (x = 0, y 5 → 6): closes the store room x 0–6, y 5–6 behind the lab's
    # north wall; the lab's east wall (x = 6) is the partition to the rooms x 6–10.
    block.append(polyline_segments([(0.0, 6.0), (0.0, 5.0)]))

    # Outer walls, walked counter-clockwise (free space on the left, i.e. inside the ring).
    a1, a2 = 2.0 + j(), 8.0 + j()  # alcoves along the south outer wall (from x = −2)
    p1 = 5.0 + j()  # pillar on the south outer wall
    south = _wall_with_features(
        (-2.0, -2.0),
        (12.0, -2.0),
        [(a1, a1 + 1.2, 0.5), (a2, a2 + 1.0, 0.5), (p1, p1 + 0.3, -0.3)],
    )
    a3, p2 = 3.0 + j(), 7.0 + j()  # along the east outer wall (from y = −2)
    east = _wall_with_features(
        (12.0, -2.0), (12.0, 8.0), [(a3, a3 + 1.2, 0.5), (p2, p2 + 0.3, -0.3)]
    )
    a4, a5, p3 = 2.5 + j(), 9.5 + j(), 6.5 + j()  # along the north outer wall (from x = 12)
    north = _wall_with_features(
        (12.0, 8.0),
        (-2.0, 8.0),
        [(a4, a4 + 1.0, 0.5), (a5, a5 + 1.2, 0.5), (p3, p3 + 0.3, -0.3)],
    )
    a6, p4 = 1.5 + j(0.2), 6.0 + j()  # along the west outer wall (from y = 8)
    west = _wall_with_features(
        (-2.0, 8.0), (-2.0, -2.0), [(a6, a6 + 1.0, 0.5), (p4, p4 + 0.3, -0.3)]
    )
    # A free-standing column in the south-west corner of the ring (off the route).
    column = box_segments(-1.4 + j(0.1), -1.4 + j(0.1), -1.1, -1.1)
    segs = np.concatenate([lab, *block, south, east, north, west, column], axis=0)
    route = np.array([[4.5, -1.0], [4.5, 3.5], [-1.0, 3.5], [-1.0, 7.0], [11.0, 7.0], [11.0, -1.0]])
    name = f"room_and_hallway(seed={seed})"
    return World2D(segs, name=name, route=route, route_turn_radius_m=1.0)


# --------------------------------------------------------------------------------------------------
# Sensor
# --------------------------------------------------------------------------------------------------


@dataclass
class RPLidarA1Model:
    """An RPLIDAR-A1-like 360° planar scanner.

    ``n_beams`` beams over 360° (default 360, 1° steps, angles CCW from the sensor x axis starting
    at 0); with ``random_angle_offset`` every scan starts at a random offset in [0, step), and
    ``angle_jitter_sigma_rad`` jitters each beam's direction (the reported angle is the true one).
    Returns closer than ``min_range_m`` or at/beyond ``max_range_m`` are "no return" (range 0,
    quality 0). Range noise is Gaussian with sigma ``range_noise_sigma_m + range_noise_per_m · r``
    (metres), times ``low_quality_noise_factor`` for beams whose quality is below
    ``low_quality_threshold``. The quality (0–255) is ``255 · cos(incidence)^incidence_exponent ·
    exp(−r / quality_range_scale_m)`` plus Gaussian noise ``quality_noise_sigma``, so near,
    perpendicular hits score high; beams below ``min_return_quality`` and a random fraction
    ``dropout_prob`` of beams return 0 with quality 0, as the RPLIDAR does.
    """

    n_beams: int = 360
    min_range_m: float = 0.15
    max_range_m: float = 12.0
    range_noise_sigma_m: float = 0.01
    range_noise_per_m: float = 0.0
    random_angle_offset: bool = False
    angle_jitter_sigma_rad: float = 0.0
    dropout_prob: float = 0.01
    quality_range_scale_m: float = 10.0
    incidence_exponent: float = 0.5
    quality_noise_sigma: float = 4.0
    low_quality_threshold: float = 50.0
    low_quality_noise_factor: float = 3.0
    min_return_quality: float = 8.0

    @property
    def angle_step_rad(self) -> float:
        """Nominal angular step between beams, in radians."""
        return 2.0 * np.pi / self.n_beams

    def beam_angles(self, rng: np.random.Generator | None = None) -> FloatArray:
        """Beam angles (n_beams,) in radians for one scan (nominal grid when ``rng`` is None)."""
        angles = np.arange(self.n_beams, dtype=float) * self.angle_step_rad
        if rng is None:
            return angles
        offset = rng.uniform(0.0, self.angle_step_rad)
        jitter = rng.standard_normal(self.n_beams) * self.angle_jitter_sigma_rad
        if self.random_angle_offset:
            angles = angles + offset
        return np.asarray(angles + jitter)

    def true_ranges(
        self, world: World2D, pose: ArrayLike, angles: ArrayLike
    ) -> tuple[FloatArray, FloatArray]:
        """Noise-free ranges (N,) in metres (inf = no hit) and |cos incidence| (N,) of the beams.

        ``pose`` is the sensor pose [x, y, theta] in the world; ``angles`` (N,) in the sensor frame.
        """
        x, y, theta = np.asarray(pose, dtype=float)
        world_angles = np.asarray(angles, dtype=float) + theta
        dirs = np.column_stack([np.cos(world_angles), np.sin(world_angles)])
        t_hit, seg = world.cast(np.array([x, y]), dirs)
        hit = seg >= 0
        cos_inc = np.zeros(len(t_hit))
        cos_inc[hit] = np.abs(np.sum(dirs[hit] * world.normals[seg[hit]], axis=1))
        return t_hit, cos_inc

    def scan(
        self,
        world: World2D,
        pose: ArrayLike,
        rng: np.random.Generator,
        timestamp: float = 0.0,
        index: int = 0,
    ) -> LaserScan:
        """One scan from sensor pose [x, y, theta] (metres, radians) in ``world``.

        Returns a ``LaserScan`` with ``ranges`` (n_beams,) in metres (0 = no return), ``angles``
        (n_beams,) CCW radians in the sensor frame, ``quality`` (n_beams,) 0–255 (0 for no return),
        ``logged_pose`` = the true pose and ``max_range_m``. The same ``rng`` state gives the same
        scan: every call draws the same amount of randomness whatever the options.
        """
        p = np.asarray(pose, dtype=float).reshape(3)
        angles = self.beam_angles(rng)
        n = self.n_beams
        # Fixed draw order so results depend only on the generator state.
        range_z = rng.standard_normal(n)
        quality_z = rng.standard_normal(n)
        drop_u = rng.random(n)

        r_true, cos_inc = self.true_ranges(world, p, angles)
        finite = np.isfinite(r_true)
        r_safe = np.where(finite, r_true, 0.0)
        signal = 255.0 * np.power(cos_inc, self.incidence_exponent)
        signal *= np.exp(-r_safe / self.quality_range_scale_m)
        quality = np.clip(np.rint(signal + self.quality_noise_sigma * quality_z), 1.0, 255.0)
        sigma = self.range_noise_sigma_m + self.range_noise_per_m * r_safe
        sigma = np.where(
            quality < self.low_quality_threshold, sigma * self.low_quality_noise_factor, sigma
        )
        ranges = r_safe + sigma * range_z
        valid = (
            finite
            & (r_true >= self.min_range_m)
            & (r_true < self.max_range_m)
            & (ranges >= self.min_range_m)
            & (ranges < self.max_range_m)
            & (signal >= self.min_return_quality)
            & (drop_u >= self.dropout_prob)
        )
        ranges = np.where(valid, ranges, 0.0)
        quality = np.where(valid, quality, 0.0)
        return LaserScan(
            ranges=ranges,
            angles=angles,
            timestamp=float(timestamp),
            quality=quality,
            logged_pose=p.copy(),
            max_range_m=self.max_range_m,
            index=int(index),
            source=f"sim:{world.name}#{index}",
        )


# --------------------------------------------------------------------------------------------------
# The A/B experiment
# --------------------------------------------------------------------------------------------------


def simulate_ab_pair(
    seed: int = 0,
    world: World2D | None = None,
    sensor: RPLidarA1Model | None = None,
) -> tuple[LaserScan, LaserScan, FloatArray]:
    """The AGV paper's A/B scan pair: two scans with B = A ⊕ (0.095 m, 0.555 m, 30°).

    Pose A is drawn from ``seed`` near (4.0, 2.8) m in ``make_room(seed)`` (or ``world``) with a
    random heading, such that both poses are at least 0.3 m from any wall. Returns
    ``(scan_a, scan_b, true_relative_pose)``, the last being B's pose [x, y, theta] in A's frame
    (metres, radians); each scan's ``logged_pose`` holds its true world pose.
    """
    world = make_room(seed) if world is None else world
    sensor = RPLidarA1Model() if sensor is None else sensor
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0xAB]))
    delta = np.array(AB_DISPLACEMENT)
    for _ in range(1000):
        pose_a = se2.pose(
            4.0 + rng.uniform(-0.2, 0.2), 2.8 + rng.uniform(-0.2, 0.2), rng.uniform(-np.pi, np.pi)
        )
        pose_b = se2.compose(pose_a, delta)
        if np.all(world.clearance(np.stack([pose_a[:2], pose_b[:2]])) >= 0.3):
            break
    else:  # pragma: no cover - only for hand-made worlds without room near (4, 2.8)
        raise ValueError("no free pose pair found near (4.0, 2.8) m in this world")
    scan_a = sensor.scan(world, pose_a, rng, timestamp=0.0, index=0)
    scan_b = sensor.scan(world, pose_b, rng, timestamp=1.0, index=1)
    return scan_a, scan_b, se2.between(pose_a, pose_b)


# --------------------------------------------------------------------------------------------------
# Routes and runs
# --------------------------------------------------------------------------------------------------


@dataclass(eq=False)
class RoundedLoop:
    """A closed path of straight pieces and circular arcs (G1-smooth), parametrised by arc length.

    Built from closed polygon waypoints (K, 2) with every corner replaced by an arc of radius
    ``turn_radius_m``; ``s = 0`` is the midpoint of the first edge (waypoint 0 → 1). ``length_m`` is
    the loop length in metres.
    """

    waypoints: FloatArray
    turn_radius_m: float = 1.0
    _starts: FloatArray = field(init=False, repr=False)
    _origins: FloatArray = field(init=False, repr=False)
    _headings: FloatArray = field(init=False, repr=False)
    _curvatures: FloatArray = field(init=False, repr=False)
    _offset: float = field(init=False, repr=False)
    length_m: float = field(init=False)

    def __post_init__(self) -> None:
        v = np.asarray(self.waypoints, dtype=float).reshape(-1, 2)
        self.waypoints = v
        k, r = len(v), float(self.turn_radius_m)
        if k < 3:
            raise ValueError("a loop needs at least 3 waypoints")
        edges = np.roll(v, -1, axis=0) - v  # edge i: v[i] → v[i+1]
        lengths = np.linalg.norm(edges, axis=1)
        if np.any(lengths < 1e-9):
            raise ValueError("repeated waypoints in loop")
        u = edges / lengths[:, None]
        u_in = np.roll(u, 1, axis=0)  # direction arriving at vertex i
        turn = np.arctan2(u_in[:, 0] * u[:, 1] - u_in[:, 1] * u[:, 0], np.sum(u_in * u, axis=1))
        if np.any(np.abs(turn) > np.deg2rad(179.0)):
            raise ValueError("loop reverses direction at a waypoint")
        tangent = r * np.tan(np.abs(turn) / 2.0)
        straight = lengths - tangent - np.roll(tangent, -1)
        if np.any(straight < -1e-9):
            raise ValueError(f"waypoints too close for turn radius {r} m")
        starts, origins, headings, curvatures, pieces = [], [], [], [], []
        s = 0.0
        for i in range(k):
            # Arc at vertex i, then the straight part of edge i.
            arc_len = r * abs(turn[i])
            p_arc = v[i] - u_in[i] * tangent[i]
            p_line = v[i] + u[i] * tangent[i]
            for origin, heading, curv, length in (
                (p_arc, np.arctan2(u_in[i, 1], u_in[i, 0]), np.sign(turn[i]) / r, arc_len),
                (p_line, np.arctan2(u[i, 1], u[i, 0]), 0.0, max(straight[i], 0.0)),
            ):
                if length <= 1e-12:
                    continue
                starts.append(s)
                origins.append(origin)
                headings.append(heading)
                curvatures.append(curv)
                pieces.append(length)
                s += length
        self._starts = np.asarray(starts)
        self._origins = np.asarray(origins)
        self._headings = np.asarray(headings)
        self._curvatures = np.asarray(curvatures)
        self.length_m = s
        self._offset = float(r * abs(turn[0]) + 0.5 * max(straight[0], 0.0))

    def poses(self, s: ArrayLike) -> FloatArray:
        """Poses (N, 3) [x, y, heading] at arc lengths ``s`` (N,) in metres (modulo the loop)."""
        s_arr = (np.asarray(s, dtype=float).reshape(-1) + self._offset) % self.length_m
        last = len(self._starts) - 1
        idx = np.clip(np.searchsorted(self._starts, s_arr, side="right") - 1, 0, last)
        ds = s_arr - self._starts[idx]
        h0, kappa, o = self._headings[idx], self._curvatures[idx], self._origins[idx]
        h = h0 + kappa * ds
        # sin(a)/a-stable closed form of the constant-curvature step.
        half = 0.5 * kappa * ds
        sinc = np.sinc(half / np.pi)  # sin(half)/half, 1 at half = 0
        chord = ds * sinc
        mid = h0 + half
        x = o[:, 0] + chord * np.cos(mid)
        y = o[:, 1] + chord * np.sin(mid)
        return np.column_stack([x, y, se2.wrap_angle(h)])


@dataclass
class OdometryNoise:
    """Wheel-odometry error model, per step and per run (all standard deviations).

    Per step of length d (metres) and heading change dθ (radians): translation noise
    ``trans_noise_frac · d`` (along and across), rotation noise ``rot_noise_frac · |dθ| +
    rot_noise_rad_per_m · d``. Per run (seeded drift): a multiplicative distance scale error with
    sigma ``scale_error_sigma`` and a heading bias in rad per metre travelled with sigma
    ``heading_drift_sigma_rad_per_m``.
    """

    trans_noise_frac: float = 0.02
    rot_noise_frac: float = 0.02
    rot_noise_rad_per_m: float = 0.005
    scale_error_sigma: float = 0.01
    heading_drift_sigma_rad_per_m: float = 0.004

    @classmethod
    def none(cls) -> OdometryNoise:
        """An error-free model: odometry equals ground truth."""
        return cls(0.0, 0.0, 0.0, 0.0, 0.0)


@dataclass(eq=False)
class SimulatedRun:
    """A simulated SLAM run: scans, ground-truth trajectory and wheel odometry.

    ``scans`` (N LaserScans, each with ``odometry`` = the odometry pose and ``logged_pose`` = the
    true pose), ``ground_truth`` and ``odometry`` as ``Trajectory2D`` (timestamps in seconds, poses
    [x, y, theta] in metres/radians), the ``world`` and ``sensor`` used, and ``path_length_m`` the
    distance travelled along the route.
    """

    scans: list[LaserScan]
    ground_truth: Trajectory2D
    odometry: Trajectory2D
    world: World2D
    sensor: RPLidarA1Model
    path_length_m: float

    def __len__(self) -> int:
        return len(self.scans)


def simulate_run(
    world: World2D,
    *,
    n_scans: int | None = None,
    seed: int = 0,
    speed_mps: float = 0.3,
    scan_rate_hz: float = 2.5,
    sensor: RPLidarA1Model | None = None,
    route: ArrayLike | None = None,
    turn_radius_m: float | None = None,
    odometry_noise: OdometryNoise | None = None,
    start_time_s: float = 0.0,
) -> SimulatedRun:
    """Drive the sensor along a closed route in ``world`` and record scans, ground truth, odometry.

    The route is ``route`` (closed waypoints (K, 2) in metres) or ``world.route``, with corners
    rounded to ``turn_radius_m`` (default ``world.route_turn_radius_m``); the heading follows the
    path tangent. Scans are taken every ``1 / scan_rate_hz`` seconds at ``speed_mps``, i.e. every
    ``speed_mps / scan_rate_hz`` metres (default 0.12 m, ≤ 6.9° of heading at 1 m turn radius).
    ``n_scans`` defaults to one loop (the last pose within one step of the first); more scans keep
    going round. Odometry starts at the true first pose and integrates the true increments with
    ``odometry_noise`` (default ``OdometryNoise()``), all seeded from ``seed``.
    """
    sensor = RPLidarA1Model() if sensor is None else sensor
    waypoints = world.route if route is None else np.asarray(route, dtype=float)
    if waypoints is None:
        raise ValueError(f"world {world.name!r} has no route; pass route=")
    if speed_mps <= 0 or scan_rate_hz <= 0:
        raise ValueError("speed_mps and scan_rate_hz must be positive")
    radius = world.route_turn_radius_m if turn_radius_m is None else float(turn_radius_m)
    loop = RoundedLoop(np.asarray(waypoints, dtype=float), turn_radius_m=radius)
    step = speed_mps / scan_rate_hz
    if n_scans is None:
        n_scans = int(np.floor(loop.length_m / step + 1e-9)) + 1
    if n_scans < 1:
        raise ValueError("n_scans must be at least 1")
    s = np.arange(n_scans, dtype=float) * step
    gt = loop.poses(s)
    times = start_time_s + np.arange(n_scans, dtype=float) / scan_rate_hz

    seq = np.random.SeedSequence([seed, 0x5C4])
    scan_rng, odo_rng = (np.random.default_rng(c) for c in seq.spawn(2))
    odo = integrate_odometry(
        gt, odo_rng, OdometryNoise() if odometry_noise is None else odometry_noise
    )

    scans = []
    for k in range(n_scans):
        scan = sensor.scan(world, gt[k], scan_rng, timestamp=float(times[k]), index=k)
        scan.odometry = odo[k].copy()
        scans.append(scan)
    return SimulatedRun(
        scans=scans,
        ground_truth=Trajectory2D(times, gt),
        odometry=Trajectory2D(times.copy(), odo),
        world=world,
        sensor=sensor,
        path_length_m=float(s[-1]),
    )


def integrate_odometry(
    gt: FloatArray, rng: np.random.Generator, noise: OdometryNoise
) -> FloatArray:
    """Noisy odometry poses (N, 3) from ground truth (N, 3): true increments plus seeded errors
    of ``noise``, starting at ``gt[0]``."""
    n = len(gt)
    scale = 1.0 + noise.scale_error_sigma * rng.standard_normal()
    bias = noise.heading_drift_sigma_rad_per_m * rng.standard_normal()
    z = rng.standard_normal((max(n - 1, 0), 3))
    odo = np.empty_like(gt)
    odo[0] = gt[0]
    if n < 2:
        return odo
    inc = se2.between_many(gt[:-1], gt[1:])
    dist = np.hypot(inc[:, 0], inc[:, 1])
    noisy = np.empty_like(inc)
    noisy[:, 0] = inc[:, 0] * scale + noise.trans_noise_frac * dist * z[:, 0]
    noisy[:, 1] = inc[:, 1] * scale + noise.trans_noise_frac * dist * z[:, 1]
    rot_sigma = noise.rot_noise_frac * np.abs(inc[:, 2]) + noise.rot_noise_rad_per_m * dist
    noisy[:, 2] = inc[:, 2] + bias * dist + rot_sigma * z[:, 2]
    for k in range(1, n):
        odo[k] = se2.compose(odo[k - 1], noisy[k - 1])
    return odo
