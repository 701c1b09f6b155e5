"""The seeded layout of a race-track world, drawn before meshing (so a lap can re-mesh it with
jitter): the ground undulation, the wall pieces and the scenery structures of every section."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from adaptive_slam.sim.track import Track
from adaptive_slam.sim.world_config import (
    LABELS,
    SECTION_KINDS,
    STRUCTURE_KINDS,
    StructureDensity,
    WorldConfig,
)

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

_EMBED_M = 0.5  # structures start this far below the smooth ground, so no gap shows on slopes


# --------------------------------------------------------------------------------------------------
# Ground undulation
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Undulation:
    """Smooth ground height h(x, y) = Σ a_k sin(k_k · (x, y) + φ_k) in metres."""

    amplitude: FloatArray  # (C,)
    wavevector: FloatArray  # (C, 2) rad/m
    phase: FloatArray  # (C,)

    @classmethod
    def from_config(cls, cfg: WorldConfig, rng: np.random.Generator) -> _Undulation:
        c = cfg.ground_components
        wavelength = cfg.ground_wavelength_m * rng.uniform(0.7, 1.4, c)
        direction = rng.uniform(0.0, np.pi, c)
        k = (2.0 * np.pi / wavelength)[:, None] * np.column_stack(
            [np.cos(direction), np.sin(direction)]
        )
        amp = np.full(c, cfg.ground_undulation_m / np.sqrt(c))
        return cls(amp, k, rng.uniform(0.0, 2.0 * np.pi, c))

    def height(self, xy: FloatArray) -> FloatArray:
        """Height (K,) at points (K, 2)."""
        arg = xy @ self.wavevector.T + self.phase
        return np.asarray(np.sin(arg) @ self.amplitude)

    def gradient(self, xy: FloatArray) -> FloatArray:
        """Gradient (K, 2) of the height at points (K, 2)."""
        arg = xy @ self.wavevector.T + self.phase
        return np.asarray((np.cos(arg) * self.amplitude) @ self.wavevector)


# --------------------------------------------------------------------------------------------------
# Layout: everything drawn from the seed, before meshing (so a lap can re-mesh it with jitter)
# --------------------------------------------------------------------------------------------------


@dataclass
class _WallPiece:
    s: FloatArray  # (S,) stations along the track
    side: float  # +1 left, −1 right
    gap_m: float  # track edge → wall face
    valid: NDArray[np.bool_]  # stations clear of other parts of the track


@dataclass
class _Layout:
    sections: list[tuple[float, float, str]]
    walls: list[_WallPiece]
    boxes: FloatArray  # (B, 7)
    box_group: IntArray
    box_label: IntArray
    cylinders: FloatArray  # (C, 5)
    cyl_group: IntArray
    cyl_label: IntArray
    cones: FloatArray  # (K, 5)
    cone_group: IntArray
    cone_label: IntArray
    n_groups: int


class _LayoutBuilder:
    """Draws sections, walls and scenery for a track from the layout random stream."""

    def __init__(self, track: Track, cfg: WorldConfig, und: _Undulation) -> None:
        self.track, self.cfg, self.und = track, cfg, und
        self.boxes: list[list[float]] = []
        self.box_meta: list[tuple[int, int]] = []
        self.cyl: list[list[float]] = []
        self.cyl_meta: list[tuple[int, int]] = []
        self.cones: list[list[float]] = []
        self.cone_meta: list[tuple[int, int]] = []
        self.group = 0
        self.starts = np.zeros((1, 2))
        self.edges = np.array([0.0, track.length_m])

    def clear_of_track(self, xy: FloatArray, margin_m: float) -> NDArray[np.bool_]:
        """Whether points (K, 2) lie at least ``margin_m`` outside every part of the track."""
        s, off = self.track.project(xy)
        wr, wl = self.track.widths_at(s)
        half = np.where(off >= 0.0, wl, wr)
        return np.asarray(np.abs(off) >= half + margin_m)

    def respects_starts(self, xy: FloatArray) -> bool:
        """Whether points (K, 2) all lie beyond the scenery start distance of the nearest track."""
        s, off = self.track.project(xy)
        wr, wl = self.track.widths_at(s)
        edge_dist = np.abs(off) - np.where(off >= 0.0, wl, wr)
        k = np.clip(np.searchsorted(self.edges, s, side="right") - 1, 0, len(self.starts) - 1)
        need = self.starts[k, np.where(off >= 0.0, 0, 1)]
        return bool(np.all(edge_dist >= need - 1e-6))

    def ground_z(self, xy: FloatArray) -> FloatArray:
        return self.und.height(np.asarray(xy, dtype=np.float64).reshape(-1, 2))

    def build(self, rng: np.random.Generator) -> _Layout:
        cfg, track = self.cfg, self.track
        n_sec = max(1, int(round(track.length_m / cfg.section_length_m)))
        if cfg.sections is not None:
            kinds = [cfg.sections[i % len(cfg.sections)] for i in range(n_sec)]
        else:
            p = np.array([cfg.p_walled, cfg.p_open, cfg.p_mixed], dtype=float)
            picks = rng.choice(len(SECTION_KINDS), size=n_sec, p=p / p.sum())
            kinds = [SECTION_KINDS[int(k)] for k in picks]
            if cfg.start_kind is not None:
                # the start/finish straight: pit wall, grandstands — where a stack is tuned
                kinds[0] = cfg.start_kind
        edges = np.linspace(0.0, track.length_m, n_sec + 1)
        outer = -1.0 if track.is_counter_clockwise else 1.0
        sections = [(float(edges[k]), float(edges[k + 1]), kind) for k, kind in enumerate(kinds)]
        # Pass 1, per section and side (column 0 left, 1 right): the wall gap (NaN: no wall) and
        # how far beyond the track edge scenery may start there: past the wall, or the clear
        # distance of an open side. Scenery must respect the start distance of whichever part
        # of the track it is nearest to, so an open stretch stays open even where another part
        # of the circuit passes close by.
        gaps = np.full((n_sec, 2), np.nan)
        self.starts = np.zeros((n_sec, 2))
        self.edges = edges
        for k, kind in enumerate(kinds):
            if kind == "walled":
                walled = [True, True]
            elif kind == "mixed":
                left = bool(rng.random() < 0.5)
                walled = [left, not left]
            else:
                walled = [False, False]
            for col in range(2):
                if walled[col]:
                    gaps[k, col] = rng.uniform(cfg.wall_gap_min_m, cfg.wall_gap_max_m)
                    self.starts[k, col] = gaps[k, col] + cfg.wall_thickness_m + 1.0
                else:
                    self.starts[k, col] = rng.uniform(cfg.open_clear_min_m, cfg.open_clear_max_m)
        # Pass 2: walls, fences, scenery.
        walls: list[_WallPiece] = []
        for k, (s0, s1, kind) in enumerate(sections):
            band: dict[float, tuple[float, float]] = {}
            for col, side in enumerate((1.0, -1.0)):
                if np.isfinite(gaps[k, col]):
                    piece = self._wall(s0, s1, side, float(gaps[k, col]))
                    walls.append(piece)
                    fence = side == outer or kind == "mixed"
                    if fence and rng.random() < cfg.catch_fence_prob:
                        self._fence(piece, float(gaps[k, col]) + cfg.wall_thickness_m)
                    band[side] = (float(self.starts[k, col]), cfg.near_band_m)
                else:
                    band[side] = (float(self.starts[k, col]), cfg.far_band_m)
            self._scenery(rng, s0, s1, cfg.density(kind), band)
        return self._finish(sections, walls)

    def _wall(self, s0: float, s1: float, side: float, gap: float) -> _WallPiece:
        n = max(2, int(np.ceil((s1 - s0) / self.cfg.ground_resolution_m)) + 1)
        s = np.linspace(s0, s1, n)
        xy, _, normal = self.track.frame_at(s)
        wr, wl = self.track.widths_at(s)
        face = xy + (side * (np.where(side > 0, wl, wr) + gap))[:, None] * normal
        back = face + side * self.cfg.wall_thickness_m * normal
        # A wall must not cut across another part of the track (a hairpin's other leg).
        valid = self.clear_of_track(face, -0.05) & self.clear_of_track(back, -0.05)
        return _WallPiece(s, side, gap, valid)

    def _fence(self, piece: _WallPiece, behind_m: float) -> None:
        cfg = self.cfg
        s = np.arange(piece.s[0], piece.s[-1], cfg.fence_pole_spacing_m)
        xy, tan, normal = self.track.frame_at(s)
        wr, wl = self.track.widths_at(s)
        r = 0.5 * cfg.fence_pole_diameter_m
        lateral = piece.side * (np.where(piece.side > 0, wl, wr) + behind_m + r + 0.05)
        pos = xy + lateral[:, None] * normal
        ok = self.clear_of_track(pos, 0.0)
        z = self.ground_z(pos)
        yaw = np.arctan2(tan[:, 1], tan[:, 0])
        for i in np.flatnonzero(ok):
            box = [pos[i, 0], pos[i, 1], z[i] - _EMBED_M, z[i] + cfg.fence_height_m, yaw[i], r, r]
            self._add("box", box, LABELS["fence"])
            self.group += 1

    def _add(self, kind: str, params: list[float], label: int) -> None:
        if kind == "box":
            self.boxes.append(params)
            self.box_meta.append((self.group, label))
        elif kind == "cyl":
            self.cyl.append(params)
            self.cyl_meta.append((self.group, label))
        else:
            self.cones.append(params)
            self.cone_meta.append((self.group, label))

    def _scenery(
        self,
        rng: np.random.Generator,
        s0: float,
        s1: float,
        density: StructureDensity,
        band: dict[float, tuple[float, float]],
    ) -> None:
        for kind in STRUCTURE_KINDS:
            count = int(rng.poisson(getattr(density, kind) * (s1 - s0) / 100.0))
            for _ in range(count):
                for _attempt in range(5):
                    side = 1.0 if rng.random() < 0.5 else -1.0
                    start, width = band[side]
                    s = float(rng.uniform(s0, s1))
                    dist = start + float(rng.uniform(0.0, width))
                    if self._place(kind, rng, s, side, dist):
                        break

    def _place(
        self, kind: str, rng: np.random.Generator, s: float, side: float, dist: float
    ) -> bool:
        """Try to place one structure; its near edge ``dist`` beyond the track edge."""
        xy, tan, normal = (a[0] for a in self.track.frame_at([s]))
        wr, wl = (float(w[0]) for w in self.track.widths_at([s]))
        edge = wl if side > 0 else wr
        yaw = float(np.arctan2(tan[1], tan[0]))
        if kind == "poles":
            r = float(rng.uniform(0.05, 0.15))
            length = depth = 2 * r
            height = float(rng.uniform(2.0, 5.0))
        elif kind == "signs":
            post = float(rng.uniform(0.1, 0.3))
            board_w, board_h = float(rng.uniform(1.0, 3.0)), float(rng.uniform(0.5, 1.2))
            height = float(rng.uniform(2.0, 5.0))
            length, depth = max(board_w, post), post
        elif kind == "grandstands":
            length, depth = float(rng.uniform(20.0, 60.0)), float(rng.uniform(8.0, 12.0))
            height = float(rng.uniform(5.0, 15.0))
        elif kind == "trees":
            trunk_r, trunk_h = float(rng.uniform(0.15, 0.3)), float(rng.uniform(2.0, 4.0))
            crown_r, crown_h = float(rng.uniform(1.5, 3.0)), float(rng.uniform(3.0, 6.0))
            length = depth = 2 * crown_r
        else:  # light_towers
            r = float(rng.uniform(0.25, 0.4))
            height = float(rng.uniform(20.0, 30.0))
            length, depth = 3.0, 2 * r
        centre = xy + side * (edge + dist + 0.5 * depth) * normal
        # The footprint outline (corners, and every ≤ 5 m along its edges) must keep the start
        # distance of the nearest part of the track.
        n_l = max(2, int(np.ceil(length / 5.0)) + 1)
        along = np.linspace(-0.5 * length, 0.5 * length, n_l)
        across = np.array([-0.5 * depth, 0.5 * depth])
        a, c = np.meshgrid(along, across)
        outline = centre + a.reshape(-1, 1) * tan + c.reshape(-1, 1) * normal
        if not self.respects_starts(outline):
            return False
        zs = self.ground_z(outline)
        z0 = float(zs.min()) - _EMBED_M
        zg = float(self.ground_z(centre[None])[0])
        cx, cy = float(centre[0]), float(centre[1])
        if kind == "poles":
            self._add("cyl", [cx, cy, z0, zg + height, r], LABELS["pole"])
        elif kind == "signs":
            self._add("box", [cx, cy, z0, zg + height, yaw, 0.5 * post, 0.5 * post], LABELS["sign"])
            # The board faces the track: long along the tangent, 0.1 m thick, on the post's top.
            board = [cx, cy, zg + height - board_h, zg + height, yaw, 0.5 * board_w, 0.05]
            self._add("box", board, LABELS["sign"])
        elif kind == "grandstands":
            # Three tiers stepping up away from the track.
            for tier in range(3):
                near = side * (tier * depth / 3.0 - 0.5 * depth)  # offset of this tier's front
                mid = centre + (near + side * 0.5 * (depth - tier * depth / 3.0)) * normal
                half_depth = 0.5 * (depth - tier * depth / 3.0)
                top = zg + height * (tier + 1) / 3.0
                box = [mid[0], mid[1], z0, top, yaw, 0.5 * length, half_depth]
                self._add("box", box, LABELS["grandstand"])
        elif kind == "trees":
            self._add("cyl", [cx, cy, z0, zg + trunk_h, trunk_r], LABELS["tree"])
            cone = [cx, cy, zg + trunk_h - 0.5, zg + trunk_h + crown_h, crown_r]
            self._add("cone", cone, LABELS["tree"])
        else:
            self._add("cyl", [cx, cy, z0, zg + height, r], LABELS["light_tower"])
            head = [cx, cy, zg + height, zg + height + 1.5, yaw, 1.5, 0.4]
            self._add("box", head, LABELS["light_tower"])
        self.group += 1
        return True

    def _finish(self, sections: list[tuple[float, float, str]], walls: list[_WallPiece]) -> _Layout:
        def arr(rows: list[list[float]], width: int) -> FloatArray:
            return np.asarray(rows, dtype=np.float64).reshape(-1, width)

        def meta(rows: list[tuple[int, int]]) -> tuple[IntArray, IntArray]:
            m = np.asarray(rows, dtype=np.int64).reshape(-1, 2)
            return m[:, 0].copy(), m[:, 1].copy()

        bg, bl = meta(self.box_meta)
        cg, cl = meta(self.cyl_meta)
        kg, kl = meta(self.cone_meta)
        return _Layout(
            sections,
            walls,
            arr(self.boxes, 7),
            bg,
            bl,
            arr(self.cyl, 5),
            cg,
            cl,
            arr(self.cones, 5),
            kg,
            kl,
            self.group,
        )
