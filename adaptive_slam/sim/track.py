"""The race tracks: real circuit layouts from the TUMFTM racetrack-database.

``Track`` is a closed centre line with the track widths to its right and left and an optional
racing line; ``read_track`` / ``read_raceline`` read the database's CSV files (errors name the
file and line), ``resolve_track`` finds a track by name (the shared data folder, then the tracks
shipped in ``adaptive_slam.sim.tracks``) or by path. The world built around a track is
:class:`~adaptive_slam.sim.track_world.TrackWorld`. All lengths are metres.
"""

from __future__ import annotations

import importlib.resources
import os
from contextlib import ExitStack
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from adaptive_slam.errors import ConfigError, InputFormatError
from adaptive_slam.paths import data_path

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

_MIN_TRACK_POINTS = 10
#: A shorter loop (or one narrower across than this) cannot carry a world (read_track refuses it).
_MIN_LOOP_M = 20.0
_MIN_LOOP_SPREAD_M = 0.5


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
