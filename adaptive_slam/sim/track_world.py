"""A simulated 3D race-track world for LiDAR localization: real track layouts, seeded scenery.

The layout is a real circuit from the TUMFTM racetrack-database (``Track``: centre line, track
widths and an optional racing line, read by ``read_track`` / ``resolve_track``). ``TrackWorld``
builds a triangle mesh around it, deterministic from ``WorldConfig.seed``: a continuous ground
height field on a curvilinear grid (arc length × lateral offset) covering the track and
``runoff_width_m`` of run-off on both sides, with a smooth undulation (a few seeded sinusoids in
world x, y) plus fine per-vertex roughness; the loop is cut into sections of ``section_length_m``,
each ``walled`` (1 m concrete barriers on both sides, an optional catch fence of thin poles on the
outer side, scenery close behind the walls), ``open`` (no walls, flat run-off with only sparse
scenery 40–80 m or more beyond the track edge) or ``mixed`` (a wall on one side, open on the
other). Walled stretches give a LiDAR localizer strong lateral constraints; open ones are nearly
featureless apart from the ground, which is what makes localization against a prior map hard there.
Scenery (poles, signs, grandstands, trees, light towers) is kept off the drivable surface of every
part of the track. The mesh goes into an Open3D ``RaycastingScene`` that ``lidar3d.cast_scan``
casts into. All lengths are metres; the world frame is the track file's x, y with z up.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from adaptive_slam.errors import ConfigError
from adaptive_slam.sim.track import Track, resolve_track
from adaptive_slam.sim.world_config import LABELS, WorldConfig
from adaptive_slam.sim.world_layout import _Layout, _LayoutBuilder, _Undulation
from adaptive_slam.sim.world_meshes import _ground_mesh, _structure_mesh, _wall_mesh

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


def _scene_from(vertices: FloatArray, triangles: IntArray) -> Any:
    """An Open3D ``RaycastingScene`` holding one triangle geometry, its BVH built right away."""
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.core.Tensor.from_numpy(np.ascontiguousarray(vertices, dtype=np.float32)),
        o3d.core.Tensor.from_numpy(np.ascontiguousarray(triangles, dtype=np.uint32)),
    )
    # Embree builds the BVH on the first query; do it now so the first scan is not slow.
    probe = np.array([[0.0, 0.0, 0.0, 0.0, 0.0, 1.0]], dtype=np.float32)
    scene.cast_rays(o3d.core.Tensor.from_numpy(probe))
    return scene


@dataclass(eq=False)
class TrackWorld:
    """A track, its seeded scenery and ground as one triangle mesh, with a ray-casting scene.

    Build with ``TrackWorld.build(track, config)``. ``sections`` lists ``(s0, s1, kind)`` in metres
    of track arc length. The mesh is ``vertices`` (V, 3) float64 metres in the world frame,
    ``triangles`` (T, 3) int64 indices wound so that their normals face outward (the ground's up),
    and ``triangle_labels`` (T,) uint8 (``LABELS``); the first ``n_ground_triangles`` triangles
    are the ground. ``mesh`` is the same as an ``open3d.t.geometry.TriangleMesh`` (float32
    positions, a ``labels`` triangle attribute) and ``scene`` an
    ``open3d.t.geometry.RaycastingScene`` holding it as geometry 0, so a hit's ``primitive_ids``
    index ``triangle_labels``. ``lap_seed`` is ``None`` for the base world and the seed of a
    ``perturbed`` lap otherwise. Building the 4 km IMS world with the default config takes about
    two seconds and a few hundred MB.
    """

    track: Track
    config: WorldConfig
    sections: list[tuple[float, float, str]]
    vertices: FloatArray = field(repr=False)
    triangles: IntArray = field(repr=False)
    triangle_labels: NDArray[np.uint8] = field(repr=False)
    n_ground_triangles: int
    lap_seed: int | None = None
    _layout: _Layout | None = field(default=None, repr=False)
    _undulation: _Undulation | None = field(default=None, repr=False)
    _scene: Any = field(default=None, repr=False)
    _ground_scene: Any = field(default=None, repr=False)
    _mesh: Any = field(default=None, repr=False)
    _section_starts: FloatArray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self._section_starts = np.array([s0 for s0, _, _ in self.sections])

    def __getstate__(self) -> dict[str, Any]:
        # Open3D scenes and meshes do not pickle; they are rebuilt on first use.
        state = dict(self.__dict__)
        state["_scene"] = state["_ground_scene"] = state["_mesh"] = None
        return state

    @classmethod
    def build(cls, track: Track | str | Path, config: WorldConfig | None = None) -> TrackWorld:
        """Build the world around ``track`` (a ``Track``, a track name or a csv path).

        Everything is drawn from ``config.seed`` (default ``WorldConfig()``): the same seed gives
        an identical mesh. Raises ``ConfigError`` for an invalid config.
        """
        trk = track if isinstance(track, Track) else resolve_track(track)
        cfg = WorldConfig() if config is None else config
        cfg.validate()
        und = _Undulation.from_config(
            cfg, np.random.default_rng(np.random.SeedSequence([cfg.seed, 2]))
        )
        layout = _LayoutBuilder(trk, cfg, und).build(
            np.random.default_rng(np.random.SeedSequence([cfg.seed, 1]))
        )
        return cls._assemble(trk, cfg, layout, und, lap_seed=None)

    @classmethod
    def _assemble(
        cls,
        track: Track,
        cfg: WorldConfig,
        layout: _Layout,
        und: _Undulation,
        lap_seed: int | None,
    ) -> TrackWorld:
        if lap_seed is None:
            rough_rng = np.random.default_rng(np.random.SeedSequence([cfg.seed, 3]))
            shifts = np.zeros((layout.n_groups, 2))
            wall_shift = np.zeros(len(layout.walls))
        else:
            rough_rng = np.random.default_rng(np.random.SeedSequence([cfg.seed, 4, lap_seed]))
            jit = np.random.default_rng(np.random.SeedSequence([cfg.seed, 5, lap_seed]))
            shifts = cfg.structure_jitter_m * jit.standard_normal((layout.n_groups, 2))
            wall_shift = cfg.structure_jitter_m * jit.standard_normal(len(layout.walls))
        gv, gt = _ground_mesh(track, cfg, und, rough_rng)
        verts, tris = [gv], [gt]
        labels = [np.zeros(len(gt), np.uint8)]
        offset = len(gv)
        for piece, shift in zip(layout.walls, wall_shift, strict=True):
            wv, wt = _wall_mesh(track, cfg, und, piece, float(shift))
            verts.append(wv)
            tris.append(wt + offset)
            labels.append(np.full(len(wt), LABELS["wall"], np.uint8))
            offset += len(wv)
        sv, st, sl = _structure_mesh(layout, shifts)
        verts.append(sv)
        tris.append(st + offset)
        labels.append(sl)
        world = cls(
            track=track,
            config=cfg,
            sections=list(layout.sections),
            vertices=np.concatenate(verts),
            triangles=np.concatenate(tris),
            triangle_labels=np.concatenate(labels),
            n_ground_triangles=len(gt),
            lap_seed=lap_seed,
            _layout=layout,
            _undulation=und,
        )
        world._scene = _scene_from(world.vertices, world.triangles)
        return world

    def perturbed(self, seed: int) -> TrackWorld:
        """The same world for another lap: structures moved, ground roughness drawn anew.

        Every structure (and each wall section, laterally) is shifted by a Gaussian of standard
        deviation ``config.structure_jitter_m`` per axis and the ground roughness is redrawn, all
        from ``(config.seed, seed)``; sections, the undulation and the layout stay the same.
        """
        assert self._layout is not None and self._undulation is not None
        return TrackWorld._assemble(self.track, self.config, self._layout, self._undulation, seed)

    @property
    def scene(self) -> Any:
        """The ``open3d.t.geometry.RaycastingScene`` of the whole mesh (geometry id 0)."""
        if self._scene is None:
            self._scene = _scene_from(self.vertices, self.triangles)
        return self._scene

    @property
    def mesh(self) -> Any:
        """The mesh as an ``open3d.t.geometry.TriangleMesh`` (built on first use, then cached)."""
        if self._mesh is None:
            import open3d as o3d

            mesh = o3d.t.geometry.TriangleMesh()
            mesh.vertex.positions = o3d.core.Tensor.from_numpy(self.vertices.astype(np.float32))
            mesh.triangle.indices = o3d.core.Tensor.from_numpy(self.triangles.astype(np.int32))
            mesh.triangle.labels = o3d.core.Tensor.from_numpy(self.triangle_labels.copy())
            self._mesh = mesh
        return self._mesh

    @property
    def n_triangles(self) -> int:
        """Number of triangles of the mesh."""
        return int(len(self.triangles))

    def section_at(self, s: float) -> str:
        """Kind of the section at track arc length ``s`` metres (wrapped around the loop)."""
        q = float(np.mod(s, self.track.length_m))
        k = int(np.searchsorted(self._section_starts, q, side="right") - 1)
        return self.sections[max(k, 0)][2]

    def smooth_height(self, xy: ArrayLike) -> FloatArray:
        """The ground's smooth undulation (K,) in metres at points (K, 2), without roughness."""
        assert self._undulation is not None
        return self._undulation.height(np.asarray(xy, dtype=np.float64).reshape(-1, 2))

    def ground_height(self, xy: ArrayLike) -> FloatArray:
        """Height (K,) of the ground mesh at points (K, 2), roughness included; NaN off the mesh.

        Exact (to float32) on the mesh: a ray is cast straight down into a scene of the ground
        triangles alone (built on first use), so structures do not hide the ground.
        """
        import open3d as o3d

        p = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        if self._ground_scene is None:
            n_tri = self.n_ground_triangles
            used = int(self.triangles[:n_tri].max()) + 1  # ground vertices come first
            self._ground_scene = _scene_from(self.vertices[:used], self.triangles[:n_tri])
        top = float(self.vertices[:, 2].max()) + 10.0
        rays = np.zeros((len(p), 6), dtype=np.float32)
        rays[:, :2] = p
        rays[:, 2] = top
        rays[:, 5] = -1.0
        t = self._ground_scene.cast_rays(o3d.core.Tensor.from_numpy(rays))["t_hit"].numpy()
        return np.where(np.isfinite(t), top - t.astype(np.float64), np.nan)

    def sensor_pose(
        self, s: ArrayLike, height_m: float = 1.2, lateral_m: ArrayLike = 0.0
    ) -> FloatArray:
        """Sensor poses (K, 4, 4) above the track at arc lengths ``s`` (K,) metres (scalar → 4×4).

        The sensor stands ``height_m`` above the smooth ground along its normal, ``lateral_m`` to
        the left of the centre line, x along the track tangent (tilted with the ground), z along
        the ground normal.
        """
        assert self._undulation is not None
        scalar = np.ndim(s) == 0
        s_arr = np.asarray(s, dtype=np.float64).reshape(-1)
        xy, tan, normal = self.track.frame_at(s_arr)
        lat = np.broadcast_to(np.asarray(lateral_m, dtype=np.float64), s_arr.shape)
        p = xy + lat[:, None] * normal
        grad = self._undulation.gradient(p)
        up = np.column_stack([-grad, np.ones(len(p))])
        up /= np.linalg.norm(up, axis=1, keepdims=True)
        fwd = np.column_stack([tan, np.zeros(len(p))])
        fwd -= np.sum(fwd * up, axis=1, keepdims=True) * up
        fwd /= np.linalg.norm(fwd, axis=1, keepdims=True)
        left = np.cross(up, fwd)
        out = np.zeros((len(p), 4, 4))
        out[:, :3, 0], out[:, :3, 1], out[:, :3, 2] = fwd, left, up
        out[:, :2, 3] = p
        out[:, 2, 3] = self._undulation.height(p)
        out[:, :3, 3] += height_m * up
        out[:, 3, 3] = 1.0
        return out[0] if scalar else out

    def pose_along(
        self,
        s0: float,
        speed_mps: float,
        t0: float = 0.0,
        height_m: float = 1.2,
        lateral_m: float = 0.0,
    ) -> Callable[[FloatArray], FloatArray]:
        """``pose_at(t)`` for ``cast_scan``: driving along the track at a constant speed.

        Returns a function of absolute times (K,) in seconds giving sensor poses (K, 4, 4) at arc
        length ``s0 + speed_mps · (t − t0)`` (see ``sensor_pose``).
        """

        def pose_at(t: FloatArray) -> FloatArray:
            s = s0 + speed_mps * (np.asarray(t, dtype=np.float64).reshape(-1) - t0)
            return self.sensor_pose(s, height_m, lateral_m)

        return pose_at

    def sample_surface(
        self,
        spacing_m: float,
        rng: np.random.Generator,
        labels: list[str] | None = None,
    ) -> tuple[FloatArray, FloatArray]:
        """Points (K, 3) and unit outward normals (K, 3) sampled uniformly on the mesh surface.

        About one point per ``spacing_m``² of area (the count is ``round(area / spacing_m²)``,
        triangles drawn in proportion to their area). ``labels`` restricts the sampling to some
        ``LABELS`` kinds (e.g. ``["wall", "fence"]``); default all. Use it to build a prior map.
        """
        if not spacing_m > 0:
            raise ConfigError(f"spacing_m must be positive, got {spacing_m!r}")
        tris = self.triangles
        if labels is not None:
            unknown = [name for name in labels if name not in LABELS]
            if unknown:
                raise ConfigError(
                    f"unknown surface labels {unknown}; expected some of {list(LABELS)}"
                )
            keep = np.isin(self.triangle_labels, [LABELS[name] for name in labels])
            tris = tris[keep]
        v0, v1, v2 = (self.vertices[tris[:, k]] for k in range(3))
        cross = np.cross(v1 - v0, v2 - v0)
        double_area = np.linalg.norm(cross, axis=1)
        total = 0.5 * float(double_area.sum())
        n = int(round(total / spacing_m**2))
        if n == 0:
            return np.zeros((0, 3)), np.zeros((0, 3))
        pick = rng.choice(len(tris), size=n, p=double_area / double_area.sum())
        r1, r2 = rng.random(n), rng.random(n)
        flip = r1 + r2 > 1.0
        r1, r2 = np.where(flip, 1.0 - r1, r1), np.where(flip, 1.0 - r2, r2)
        pts = v0[pick] + r1[:, None] * (v1 - v0)[pick] + r2[:, None] * (v2 - v0)[pick]
        normals = cross[pick] / double_area[pick, None]
        return pts, normals
