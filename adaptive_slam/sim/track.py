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

import importlib.resources
import os
from collections.abc import Callable
from contextlib import ExitStack
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from adaptive_slam.config_build import (
    NON_NEGATIVE,
    POSITIVE,
    UNIT,
    UNIT_OPEN_LOW,
    at_least,
    domains,
)
from adaptive_slam.errors import ConfigError, InputFormatError
from adaptive_slam.paths import data_path

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

#: The section kinds of a ``TrackWorld``.
SECTION_KINDS: tuple[str, ...] = ("walled", "open", "mixed")

#: Label of each triangle of ``TrackWorld.mesh`` (``TrackWorld.triangle_labels``).
LABELS: dict[str, int] = {
    "ground": 0,
    "wall": 1,
    "fence": 2,
    "pole": 3,
    "sign": 4,
    "grandstand": 5,
    "tree": 6,
    "light_tower": 7,
}

#: Structure kinds whose density per section kind ``StructureDensity`` sets.
STRUCTURE_KINDS: tuple[str, ...] = ("poles", "signs", "grandstands", "trees", "light_towers")

_MIN_TRACK_POINTS = 10
#: A shorter loop (or one narrower across than this) cannot carry a world (read_track refuses it).
_MIN_LOOP_M = 20.0
_MIN_LOOP_SPREAD_M = 0.5
_EMBED_M = 0.5  # structures start this far below the smooth ground, so no gap shows on slopes


# --------------------------------------------------------------------------------------------------
# Track layout
# --------------------------------------------------------------------------------------------------


@dataclass(eq=False)
class Track:
    """A closed race track: centre line, track widths and an optional racing line (metres).

    ``centre`` (N, 2) is the closed centre line (the last point joins back to the first, which is
    not repeated), ``w_right`` / ``w_left`` (N,) the distances from it to the right / left track
    edge seen in the driving direction, ``raceline`` (M, 2) an optional racing line. Derived:
    ``s`` (N,) the arc length of each centre point from point 0 and ``length_m`` the loop length
    (closing segment included). Positions between points are linear; tangents are interpolated
    between per-point tangents (central differences), so frames turn smoothly.
    """

    name: str
    centre: FloatArray
    w_right: FloatArray
    w_left: FloatArray
    raceline: FloatArray | None = None
    s: FloatArray = field(init=False, repr=False)
    length_m: float = field(init=False)
    _tangents: FloatArray = field(init=False, repr=False)
    _tree: Any = field(default=None, init=False, repr=False)

    def __post_init__(self) -> None:
        self.centre = np.asarray(self.centre, dtype=np.float64).reshape(-1, 2)
        n = len(self.centre)
        self.w_right = np.broadcast_to(np.asarray(self.w_right, dtype=np.float64), (n,)).copy()
        self.w_left = np.broadcast_to(np.asarray(self.w_left, dtype=np.float64), (n,)).copy()
        if self.raceline is not None:
            self.raceline = np.asarray(self.raceline, dtype=np.float64).reshape(-1, 2)
        if n < 3:
            raise ValueError("a track needs at least 3 centre-line points")
        if not (np.all(np.isfinite(self.centre)) and np.all(np.isfinite(self.w_right))):
            raise ValueError("track coordinates must be finite")
        if np.any(self.w_right < 0) or np.any(self.w_left < 0):
            raise ValueError("track widths must be non-negative")
        seg = np.linalg.norm(np.roll(self.centre, -1, axis=0) - self.centre, axis=1)
        if np.any(seg < 1e-9):
            raise ValueError("repeated consecutive centre-line points")
        self.s = np.concatenate([[0.0], np.cumsum(seg[:-1])])
        self.length_m = float(seg.sum())
        chord = np.roll(self.centre, -1, axis=0) - np.roll(self.centre, 1, axis=0)
        self._tangents = chord / np.linalg.norm(chord, axis=1, keepdims=True)

    def __getstate__(self) -> dict[str, Any]:
        state = dict(self.__dict__)
        state["_tree"] = None
        return state

    @property
    def is_counter_clockwise(self) -> bool:
        """True when the loop runs counter-clockwise seen from above (its inside on the left)."""
        x, y = self.centre[:, 0], self.centre[:, 1]
        return bool(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y) > 0.0)

    def _locate(self, s: ArrayLike) -> tuple[IntArray, IntArray, FloatArray]:
        """Segment start index, end index and fraction along it for arc lengths ``s`` (K,)."""
        q = np.mod(np.asarray(s, dtype=np.float64).reshape(-1), self.length_m)
        i = np.clip(np.searchsorted(self.s, q, side="right") - 1, 0, len(self.s) - 1)
        j = (i + 1) % len(self.s)
        s_end = np.where(j == 0, self.length_m, self.s[j])
        frac = (q - self.s[i]) / (s_end - self.s[i])
        return i, j, frac

    def frame_at(self, s: ArrayLike) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Position (K, 2), unit tangent (K, 2) and unit left normal (K, 2) at arc lengths (K,).

        ``s`` in metres wraps around the loop (any real value is valid). The left normal is the
        tangent turned by +90° (towards ``w_left``).
        """
        i, j, f = self._locate(s)
        fc = f[:, None]
        xy = (1.0 - fc) * self.centre[i] + fc * self.centre[j]
        tan = (1.0 - fc) * self._tangents[i] + fc * self._tangents[j]
        tan /= np.linalg.norm(tan, axis=1, keepdims=True)
        normal = np.column_stack([-tan[:, 1], tan[:, 0]])
        return xy, tan, normal

    def widths_at(self, s: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Right and left track half-widths (K,) in metres at arc lengths ``s`` (K,), wrapped."""
        i, j, f = self._locate(s)
        return (
            (1.0 - f) * self.w_right[i] + f * self.w_right[j],
            (1.0 - f) * self.w_left[i] + f * self.w_left[j],
        )

    def resampled(self, step_m: float) -> Track:
        """The same loop with centre points every ``step_m`` metres (rounded to fit the loop).

        Widths are interpolated; the racing line is kept as it is.
        """
        if not step_m > 0:
            raise ValueError(f"step_m must be positive, got {step_m}")
        n = max(_MIN_TRACK_POINTS, int(round(self.length_m / step_m)))
        s = np.arange(n) * (self.length_m / n)
        xy, _, _ = self.frame_at(s)
        wr, wl = self.widths_at(s)
        rl = None if self.raceline is None else self.raceline.copy()
        return Track(self.name, xy, wr, wl, rl)

    def project(self, xy: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Arc length (K,) of the nearest centre-line point and signed lateral offset (K,) of xy.

        ``xy`` (K, 2) in metres; the offset is positive to the left of the driving direction and
        its magnitude is the distance to the centre line (the nearest of the polyline's segments
        next to the nearest centre point, which is exact for points near the track).
        """
        from scipy.spatial import cKDTree

        p = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        if self._tree is None:
            self._tree = cKDTree(self.centre)
        _, nearest = self._tree.query(p)
        n = len(self.centre)
        best_d = np.full(len(p), np.inf)
        best_s = np.zeros(len(p))
        best_q = np.zeros_like(p)
        for start in ((nearest - 1) % n, nearest):
            a, b = self.centre[start], self.centre[(start + 1) % n]
            d = b - a
            t = np.clip(np.sum((p - a) * d, axis=1) / np.sum(d * d, axis=1), 0.0, 1.0)
            q = a + t[:, None] * d
            dist = np.linalg.norm(p - q, axis=1)
            better = dist < best_d
            seg_len = np.linalg.norm(d, axis=1)
            best_d = np.where(better, dist, best_d)
            best_s = np.where(better, self.s[start] + t * seg_len, best_s)
            best_q = np.where(better[:, None], q, best_q)
        _, _, normal = self.frame_at(best_s)
        side = np.where(np.sum((p - best_q) * normal, axis=1) >= 0.0, 1.0, -1.0)
        return np.mod(best_s, self.length_m), side * best_d


def _read_numeric_csv(path: Path, n_cols: int) -> FloatArray:
    """Rows of a comma-separated file of ``n_cols`` numbers; ``#`` lines and blank lines skipped."""
    rows: list[list[float]] = []
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise InputFormatError(path, None, f"cannot read file: {exc}") from exc
    except UnicodeDecodeError as exc:
        raise InputFormatError(path, None, f"not a text file: {exc}") from exc
    for lineno, line in enumerate(text.splitlines(), start=1):
        stripped = line.strip()
        if not stripped or stripped.startswith("#"):
            continue
        fields = [f.strip() for f in stripped.split(",")]
        if len(fields) != n_cols:
            raise InputFormatError(
                path, lineno, f"expected {n_cols} comma-separated columns, found {len(fields)}"
            )
        values = []
        for f in fields:
            try:
                v = float(f)
            except ValueError:
                raise InputFormatError(path, lineno, f"non-numeric value {f!r}") from None
            if not np.isfinite(v):
                raise InputFormatError(path, lineno, f"non-finite value {f!r}")
            values.append(v)
        rows.append(values)
    if len(rows) < _MIN_TRACK_POINTS:
        raise InputFormatError(
            path, None, f"needs at least {_MIN_TRACK_POINTS} points, found {len(rows)}"
        )
    return np.asarray(rows, dtype=np.float64)


def _dedupe_loop(points: FloatArray) -> NDArray[np.bool_]:
    """Mask of the rows to keep: drop repeated consecutive points and a repeated closing point."""
    keep = np.ones(len(points), dtype=bool)
    keep[1:] = np.linalg.norm(np.diff(points[:, :2], axis=0), axis=1) > 1e-9
    last = int(np.flatnonzero(keep)[-1])
    if last > 0 and np.linalg.norm(points[last, :2] - points[0, :2]) <= 1e-9:
        keep[last] = False
    return keep


def read_track(path: str | Path) -> Track:
    """Read a TUMFTM track file ``# x_m,y_m,w_tr_right_m,w_tr_left_m`` (closed loop, metres).

    Lines starting with ``#`` are comments. Raises ``InputFormatError`` naming the file and line
    for a wrong column count, a non-numeric or negative value, and naming the file for fewer than
    10 points. Repeated consecutive points and a repeated closing point are dropped. The track is
    named after the file stem; it carries no racing line (``resolve_track`` adds one).
    """
    p = Path(path)
    rows = _read_numeric_csv(p, 4)
    for k, row in enumerate(rows):
        if row[2] < 0 or row[3] < 0:
            raise InputFormatError(p, _data_line_number(p, k), "negative track width")
    keep = _dedupe_loop(rows)
    rows = rows[keep]
    if len(rows) < _MIN_TRACK_POINTS:
        raise InputFormatError(
            p, None, f"needs at least {_MIN_TRACK_POINTS} distinct points, found {len(rows)}"
        )
    _check_loop_shape(p, rows[:, :2], np.flatnonzero(keep))
    return Track(p.stem, rows[:, :2], rows[:, 2], rows[:, 3])


def _check_loop_shape(path: Path, xy: FloatArray, data_index: IntArray) -> None:
    """Refuse a centre line that passes the reader but no world can be built on: a loop shorter
    than :data:`_MIN_LOOP_M`, points that all lie on one line (the loop encloses nothing), or a
    point where the line turns straight back (its two neighbours coincide: no tangent)."""
    seg = np.linalg.norm(np.roll(xy, -1, axis=0) - xy, axis=1)
    length = float(seg.sum())
    if length < _MIN_LOOP_M:
        raise InputFormatError(
            path, None, f"the loop is {length:.3g} m long; a track needs at least {_MIN_LOOP_M} m"
        )
    centred = xy - xy.mean(axis=0)
    spread = np.linalg.svd(centred, compute_uv=False) / np.sqrt(len(xy))
    if spread[1] < _MIN_LOOP_SPREAD_M:
        raise InputFormatError(
            path,
            None,
            f"the centre-line points lie on one line ({spread[1]:.3g} m across it): "
            "the loop encloses no area",
        )
    chord = np.linalg.norm(np.roll(xy, -1, axis=0) - np.roll(xy, 1, axis=0), axis=1)
    bad = np.flatnonzero(chord < 1e-9)
    if len(bad):
        raise InputFormatError(
            path,
            _data_line_number(path, int(data_index[bad[0]])),
            "the centre line turns straight back here (its two neighbours coincide)",
        )


def _data_line_number(path: Path, index: int) -> int | None:
    """Line number (1-based) of the ``index``-th data row of a csv file (comments skipped)."""
    count = -1
    for lineno, line in enumerate(path.read_text(encoding="utf-8").splitlines(), start=1):
        stripped = line.strip()
        if stripped and not stripped.startswith("#"):
            count += 1
            if count == index:
                return lineno
    return None


def read_raceline(path: str | Path) -> FloatArray:
    """Read a TUMFTM racing line file ``# x_m,y_m`` → (M, 2) metres (closed loop).

    Raises ``InputFormatError`` with file and line as ``read_track`` does.
    """
    p = Path(path)
    rows = _read_numeric_csv(p, 2)
    return np.asarray(rows[_dedupe_loop(rows)], dtype=np.float64)


def _embedded_tracks() -> importlib.resources.abc.Traversable:
    """The folder of track files shipped inside the package."""
    return importlib.resources.files("adaptive_slam.sim").joinpath("tracks")


def _track_files() -> dict[str, tuple[str, Any]]:
    """Known tracks: lower-case name → (name, location); the shared data root wins over the copy."""
    found: dict[str, tuple[str, Any]] = {}
    embedded = _embedded_tracks()
    if embedded.is_dir():
        for entry in embedded.iterdir():
            if entry.name.endswith(".csv"):
                stem = entry.name[: -len(".csv")]
                found[stem.lower()] = (stem, entry)
    folder = data_path("tracks")
    if folder is not None and folder.is_dir():
        for file in folder.glob("*.csv"):
            found[file.stem.lower()] = (file.stem, file)
    return found


def available_tracks() -> list[str]:
    """Names of the tracks ``resolve_track`` knows (shared data folder and embedded), sorted."""
    return sorted(name for name, _ in _track_files().values())


def resolve_track(name_or_path: str | Path) -> Track:
    """A track from a csv path or a track name such as ``"IMS"`` (case-insensitive).

    A name is looked up in ``data_path("tracks")`` (with its racing line from
    ``data_path("racelines")`` when present) and falls back to the copy embedded in
    ``adaptive_slam/sim/tracks``; an unknown name raises ``ConfigError`` listing the available
    names. For a path, a racing line of the same file name in a sibling ``racelines`` folder (the
    database's layout) is read too.
    """
    text = str(name_or_path)
    as_path = Path(text).expanduser()
    if isinstance(name_or_path, Path) or text.endswith(".csv") or os.sep in text:
        if not as_path.is_file():
            raise ConfigError(f"track file {text!r} does not exist")
        track = read_track(as_path)
        sibling = as_path.parent.parent / "racelines" / as_path.name
        if sibling.is_file():
            track.raceline = read_raceline(sibling)
        return track
    files = _track_files()
    hit = files.get(text.lower())
    if hit is None:
        raise ConfigError(
            f"unknown track {text!r}; available: {', '.join(available_tracks()) or '(none)'}"
        )
    name, location = hit
    with ExitStack() as stack:
        local = stack.enter_context(importlib.resources.as_file(location))
        track = read_track(local)
    racelines = data_path("racelines")
    if racelines is not None:
        rl_file = racelines / f"{name}.csv"
        if rl_file.is_file():
            track.raceline = read_raceline(rl_file)
    return track


# --------------------------------------------------------------------------------------------------
# World configuration
# --------------------------------------------------------------------------------------------------


@domains(
    poles=NON_NEGATIVE,
    signs=NON_NEGATIVE,
    grandstands=NON_NEGATIVE,
    trees=NON_NEGATIVE,
    light_towers=NON_NEGATIVE,
)
@dataclass
class StructureDensity:
    """Expected number of structures per 100 m of section length, both sides together.

    Counts are Poisson-distributed. ``poles``: thin cylinders 0.1–0.3 m wide, 2–5 m tall;
    ``signs``: a 0.1–0.3 m post 2–5 m tall with a 1–3 m board at its top; ``grandstands``: stepped
    stands 20–60 m long, about 10 m deep, 5–15 m tall; ``trees``: a trunk and a conical crown,
    5–10 m tall; ``light_towers``: 20–30 m masts with a lamp head.
    """

    poles: float = 0.0
    signs: float = 0.0
    grandstands: float = 0.0
    trees: float = 0.0
    light_towers: float = 0.0


def _walled_density() -> StructureDensity:
    return StructureDensity(poles=3.0, signs=1.0, grandstands=0.3, trees=0.5, light_towers=0.3)


def _open_density() -> StructureDensity:
    # nothing near the track, but scenery in the far band (40–120 m): only a long range, fine
    # voxels or a wide search radius keep it — the trade-off of the racing paper's open fields
    return StructureDensity(poles=1.0, signs=0.3, grandstands=0.2, trees=3.0, light_towers=0.5)


def _mixed_density() -> StructureDensity:
    return StructureDensity(poles=1.5, signs=0.5, grandstands=0.15, trees=0.5, light_towers=0.2)


@domains(
    seed=NON_NEGATIVE,
    section_length_m=POSITIVE,
    p_walled=NON_NEGATIVE,
    p_open=NON_NEGATIVE,
    p_mixed=NON_NEGATIVE,
    wall_height_m=POSITIVE,
    wall_thickness_m=POSITIVE,
    wall_gap_min_m=NON_NEGATIVE,
    wall_gap_max_m=NON_NEGATIVE,
    catch_fence_prob=UNIT,
    fence_height_m=POSITIVE,
    fence_pole_spacing_m=POSITIVE,
    fence_pole_diameter_m=POSITIVE,
    near_band_m=NON_NEGATIVE,
    open_clear_min_m=NON_NEGATIVE,
    open_clear_max_m=NON_NEGATIVE,
    far_band_m=NON_NEGATIVE,
    runoff_width_m=NON_NEGATIVE,
    inner_clip_fraction=UNIT_OPEN_LOW,
    ground_resolution_m=POSITIVE,
    ground_undulation_m=NON_NEGATIVE,
    ground_wavelength_m=POSITIVE,
    ground_components=at_least(1),
    ground_roughness_m=NON_NEGATIVE,
    structure_jitter_m=NON_NEGATIVE,
)
@dataclass
class WorldConfig:
    """Parameters of a ``TrackWorld`` (lengths in metres, probabilities in [0, 1]).

    The loop is cut into ``round(length / section_length_m)`` equal sections whose kind is drawn
    with probabilities ``p_walled`` / ``p_open`` / ``p_mixed`` (normalised), or taken from
    ``sections`` (cycled) when given. A walled section has barriers on both sides and, with
    probability ``catch_fence_prob``, a catch fence behind the outer one (the outside of the
    loop); a mixed section has one barrier (side drawn) and maybe a fence behind it; an open side
    has nothing within its clear distance (drawn in ``open_clear_min_m``–``open_clear_max_m``
    from the track edge). Scenery keeps the clearance of whichever part of the track it is
    nearest to. The ground height is a sum of ``ground_components`` seeded sinusoids (wavelengths
    0.7–1.4 × ``ground_wavelength_m``, each of amplitude ``ground_undulation_m /
    sqrt(ground_components)``, so the sum spreads like one sinusoid of amplitude
    ``ground_undulation_m``) plus Gaussian per-vertex roughness; the run-off is clipped to
    ``inner_clip_fraction`` of the curvature radius on the inside of bends so the grid does not
    fold. Call ``validate`` (``TrackWorld.build`` does) to check the values.
    """

    seed: int = 0  # draws sections, walls, scenery, undulation and roughness
    section_length_m: float = 250.0  # target section length along the centre line
    p_walled: float = 0.4  # probability of a walled section
    p_open: float = 0.35  # probability of an open section
    p_mixed: float = 0.25  # probability of a section walled on one side only
    sections: list[str] | None = None  # explicit kinds ("walled"/"open"/"mixed"), cycled
    start_kind: str | None = "walled"  # kind of the first (start/finish) section when random
    wall_height_m: float = 1.0  # concrete barrier height above the ground
    wall_thickness_m: float = 0.5  # barrier thickness
    wall_gap_min_m: float = 0.0  # track edge → barrier face, drawn per section and side …
    wall_gap_max_m: float = 3.0  # … between these two
    catch_fence_prob: float = 0.7  # probability of a catch fence behind a section's outer wall
    fence_height_m: float = 4.0  # fence pole height above the ground
    fence_pole_spacing_m: float = 4.0  # distance between fence poles along the track
    fence_pole_diameter_m: float = 0.1  # fence pole width (square section)
    near_band_m: float = 30.0  # behind a wall, scenery stands within this band (from 1 m behind)
    open_clear_min_m: float = 40.0  # open side: track edge → first scenery, drawn per side …
    open_clear_max_m: float = 80.0  # … between these two
    far_band_m: float = 40.0  # open side: scenery stands within this band beyond the clear zone
    walled_density: StructureDensity = field(default_factory=_walled_density)  # per 100 m
    open_density: StructureDensity = field(default_factory=_open_density)  # per 100 m
    mixed_density: StructureDensity = field(default_factory=_mixed_density)  # per 100 m
    runoff_width_m: float = 100.0  # ground beyond each track edge (a LiDAR sees ground to here)
    inner_clip_fraction: float = 0.8  # inside a bend, run-off ≤ this × curvature radius
    ground_resolution_m: float = 1.0  # ground grid spacing along and across the track
    ground_undulation_m: float = 0.3  # amplitude of the smooth undulation
    ground_wavelength_m: float = 100.0  # mean wavelength of the undulation
    ground_components: int = 4  # number of sinusoids of the undulation
    ground_roughness_m: float = 0.005  # std of the random z offset of every ground vertex
    structure_jitter_m: float = 0.05  # per-lap std of structure positions (``perturbed``)

    def validate(self) -> None:
        """Raise ``ConfigError`` naming the first invalid key and its value."""
        positive = (
            "section_length_m",
            "wall_height_m",
            "wall_thickness_m",
            "fence_height_m",
            "fence_pole_spacing_m",
            "fence_pole_diameter_m",
            "ground_resolution_m",
            "ground_wavelength_m",
        )
        for key in positive:
            if not getattr(self, key) > 0:
                raise ConfigError(f"world.{key} must be positive, got {getattr(self, key)!r}")
        non_negative = (
            "p_walled",
            "p_open",
            "p_mixed",
            "wall_gap_min_m",
            "near_band_m",
            "open_clear_min_m",
            "far_band_m",
            "runoff_width_m",
            "ground_undulation_m",
            "ground_roughness_m",
            "structure_jitter_m",
        )
        for key in non_negative:
            if not getattr(self, key) >= 0:
                raise ConfigError(f"world.{key} must be non-negative, got {getattr(self, key)!r}")
        if self.wall_gap_max_m < self.wall_gap_min_m:
            raise ConfigError(f"world.wall_gap_max_m {self.wall_gap_max_m!r} < wall_gap_min_m")
        if self.open_clear_max_m < self.open_clear_min_m:
            raise ConfigError(
                f"world.open_clear_max_m {self.open_clear_max_m!r} < open_clear_min_m"
            )
        if not 0.0 <= self.catch_fence_prob <= 1.0:
            raise ConfigError(
                f"world.catch_fence_prob must be in [0, 1], got {self.catch_fence_prob}"
            )
        if not 0.0 < self.inner_clip_fraction <= 1.0:
            raise ConfigError(
                f"world.inner_clip_fraction must be in (0, 1], got {self.inner_clip_fraction}"
            )
        if self.ground_components < 1:
            raise ConfigError(f"world.ground_components must be ≥ 1, got {self.ground_components}")
        if self.sections is not None:
            if len(self.sections) == 0:
                raise ConfigError("world.sections must not be empty (use null for random kinds)")
            for kind in self.sections:
                if kind not in SECTION_KINDS:
                    raise ConfigError(
                        f"world.sections: unknown kind {kind!r}; expected one of {SECTION_KINDS}"
                    )
        if self.start_kind is not None and self.start_kind not in SECTION_KINDS:
            raise ConfigError(
                f"world.start_kind: unknown kind {self.start_kind!r}; expected one of "
                f"{SECTION_KINDS}"
            )
        if self.sections is None and self.p_walled + self.p_open + self.p_mixed <= 0:
            raise ConfigError("world.p_walled + p_open + p_mixed must be positive")
        for kind in SECTION_KINDS:
            density = getattr(self, f"{kind}_density")
            for name in STRUCTURE_KINDS:
                if not getattr(density, name) >= 0:
                    raise ConfigError(f"world.{kind}_density.{name} must be non-negative")

    def density(self, kind: str) -> StructureDensity:
        """The structure density of a section kind."""
        density: StructureDensity = getattr(self, f"{kind}_density")
        return density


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


# --------------------------------------------------------------------------------------------------
# The world
# --------------------------------------------------------------------------------------------------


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
