"""Reader for CARMEN laser logs (plain text or gzip), as used by the Radish / Freiburg datasets.

Laser messages read (one message a line, fields separated by white space):

* ``FLASER`` / ``RLASER`` (front / rear laser, old format):
  ``FLASER n r_1..r_n x y theta odom_x odom_y odom_theta timestamp host logger_timestamp``.
  Field of view 180°, first beam at −90°; the angular step is π/(n−1) for odd n (181, 361:
  beams at both ends) and π/n for even n (180, 360). ``x y theta`` is the logged pose (in the
  SLAM-corrected logs the corrected pose), ``odom_*`` the odometry. These messages carry no
  maximum range: it is the ``max_range_m`` argument, else the last ``PARAM
  robot_front_laser_max`` (``robot_rear_laser_max`` for RLASER; ``laser_front_laser_max`` /
  ``laser_rear_laser_max`` are accepted too) seen before the scan, else 81.0 m (a SICK LMS
  reports 81.91 m, just beyond, for "no return").
* ``ROBOTLASER1``: ``ROBOTLASER1 laser_type start_angle fov angular_res max_range accuracy
  remission_mode n r_1..r_n k rem_1..rem_k laser_x laser_y laser_theta robot_x robot_y robot_theta
  laser_tv laser_rv forward_safety_dist side_safty_dist turn_axis timestamp host logger_timestamp``.
  Beam i is at ``start_angle + i * angular_res``; the logged pose is the laser pose, the
  odometry the robot pose.
* ``RAWLASER1`` … ``RAWLASER4``: ``RAWLASER1 laser_type start_angle fov angular_res max_range
  accuracy remission_mode n r_1..r_n k rem_1..rem_k timestamp host logger_timestamp`` (no pose).

Remissions are read for validation but not kept (they are not a quality measure).

``ODOM x y theta tv rv accel timestamp host logger_timestamp`` lines are the wheel-odometry
stream. With ``interpolate_odometry`` (the default) each scan's odometry is that stream
interpolated at the scan's own timestamp, between the last ODOM reading before the scan and the
first after it in file order (x, y linearly, θ the shorter way round), as the field does it: the
pose fields of a laser line hold the last reading *before* the scan, up to one odometry period
stale. Nothing is reordered: a log's messages stay in file order, and where a scan's timestamp
does not lie between those two readings' (Intel's raw log stamps 631 scans earlier than the scan
before them, and some readings late), the scan keeps the odometry of its own line;
:class:`ScanLog` counts the scans and readings out of time order and the scans interpolated.
Every other line (``PARAM``, ``NEFF``, ``SYNC``, ``TRUEPOS``, ``#`` comments, blank lines) is
ignored. Ranges are in metres, angles in radians, counter-clockwise, 0 = the laser's x axis.
"""

from __future__ import annotations

import gzip
import math
import zlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import IO

import numpy as np
from numpy.typing import NDArray

from adaptive_slam.datasets.log import ScanLog
from adaptive_slam.datasets.scan import LaserScan
from adaptive_slam.errors import InputFormatError

FloatArray = NDArray[np.float64]

DEFAULT_SICK_MAX_RANGE_M = 81.0
"""Maximum range (m) given to FLASER/RLASER scans when neither the caller nor a PARAM sets one."""

LASER_MESSAGES = (
    "FLASER",
    "RLASER",
    "ROBOTLASER1",
    "RAWLASER1",
    "RAWLASER2",
    "RAWLASER3",
    "RAWLASER4",
)

_GZIP_MAGIC = b"\x1f\x8b"
_MAX_RANGE_PARAMS = {
    "robot_front_laser_max": "FLASER",
    "laser_front_laser_max": "FLASER",
    "robot_rear_laser_max": "RLASER",
    "laser_rear_laser_max": "RLASER",
}
_FLASER_FORMAT = "n r_1..r_n x y theta odom_x odom_y odom_theta timestamp host logger_timestamp"


class _Malformed(Exception):
    """A laser line does not follow its format (internal; becomes an InputFormatError)."""


@dataclass
class _Parsed:
    ranges: FloatArray
    angles: FloatArray
    timestamp: float
    odometry: FloatArray | None
    logged_pose: FloatArray | None
    max_range_m: float | None  # None: the FLASER/RLASER default applies


def open_text(path: str | Path) -> IO[str]:
    """Open ``path`` for reading text, decompressing it when it starts with the gzip magic bytes.

    Lines are split on ``\\n`` only, so that line numbers match what editors and ``wc -l`` show;
    bytes that are not UTF-8 are replaced (they then fail the numeric parse of the line they sit
    on).
    """
    path = Path(path)
    with open(path, "rb") as probe:
        magic = probe.read(2)
    if magic == _GZIP_MAGIC:
        return gzip.open(path, "rt", encoding="utf-8", errors="replace", newline="\n")
    return open(path, encoding="utf-8", errors="replace", newline="\n")


class checked_text:  # noqa: N801 (used like open())
    """``with checked_text(path) as lines:`` — :func:`open_text`'s lines, with a file that cannot
    be read or decompressed (a damaged gzip, an I/O error) raising :class:`InputFormatError`
    naming the file and the line it stopped at."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.lineno = 0

    def __enter__(self) -> Iterator[str]:
        try:
            self._handle = open_text(self.path)
        except OSError as exc:
            raise InputFormatError(self.path, None, f"cannot open ({exc})") from None
        return self._lines()

    def __exit__(self, *exc: object) -> None:
        self._handle.close()

    def _lines(self) -> Iterator[str]:
        try:
            for line in self._handle:
                self.lineno += 1
                yield line
        except (OSError, EOFError, zlib.error) as exc:
            raise InputFormatError(
                self.path, self.lineno + 1, f"cannot read the file ({exc})"
            ) from None


def _floats(tokens: list[str], what: str) -> FloatArray:
    try:
        return np.array(tokens, dtype=float)
    except ValueError:
        bad = next((t for t in tokens if not _is_float(t)), "?")
        raise _Malformed(f"non-numeric {what} {bad!r}") from None


def _is_float(token: str) -> bool:
    try:
        float(token)
    except ValueError:
        return False
    return True


def _count(parts: list[str], index: int, what: str, minimum: int) -> int:
    if len(parts) <= index:
        raise _Malformed(f"line ends before the {what}")
    try:
        value = int(parts[index])
    except ValueError:
        raise _Malformed(f"{what} {parts[index]!r} is not an integer") from None
    if value < minimum:
        raise _Malformed(f"{what} is {value}, must be at least {minimum}")
    return value


def _require_finite(values: FloatArray, what: str) -> None:
    if not np.all(np.isfinite(values)):
        raise _Malformed(f"NaN or infinite {what}")


@lru_cache(maxsize=32)
def _flaser_angles(n: int) -> FloatArray:
    step = math.pi / (n - 1) if n % 2 == 1 else math.pi / n
    angles = -0.5 * math.pi + step * np.arange(n, dtype=float)
    angles.setflags(write=False)
    return angles


def _parse_flaser(parts: list[str]) -> _Parsed:
    n = _count(parts, 1, "number of readings", 1)
    if len(parts) != n + 11:
        raise _Malformed(
            f"{len(parts) - 1} fields after the message name, expected {n + 10} for {n} readings "
            f"({parts[0]} {_FLASER_FORMAT})"
        )
    values = _floats(parts[2 : n + 9], "range, pose or timestamp")
    _floats(parts[n + 10 : n + 11], "logger_timestamp")
    tail = values[n:]
    _require_finite(tail, "pose, odometry or timestamp")
    return _Parsed(
        ranges=values[:n],
        angles=_flaser_angles(n).copy(),
        timestamp=float(tail[6]),
        odometry=tail[3:6].copy(),
        logged_pose=tail[0:3].copy(),
        max_range_m=None,
    )


def _parse_laser_config(parts: list[str]) -> tuple[FloatArray, int]:
    """Fields 1–7 (laser_type … remission_mode) and the reading count of ROBOTLASER/RAWLASER."""
    if len(parts) < 9:
        raise _Malformed(
            f"{len(parts) - 1} fields, expected at least 8 (laser_type start_angle fov angular_res "
            "max_range accuracy remission_mode num_readings)"
        )
    config = _floats(parts[1:8], "laser configuration value")
    _require_finite(config, "laser configuration value")
    if config[4] <= 0:
        raise _Malformed(f"max_range is {config[4]:g}, must be positive")
    n = _count(parts, 8, "num_readings", 1)
    return config, n


def _parse_ranges_and_remissions(parts: list[str], n: int, n_tail: int) -> tuple[FloatArray, int]:
    """Ranges after field 8, then the remission block; checks the total field count."""
    k = _count(parts, 9 + n, "num_remissions", 0)
    expected = 10 + n + k + n_tail
    if len(parts) != expected:
        raise _Malformed(
            f"{len(parts) - 1} fields after the message name, expected {expected - 1} for "
            f"{n} readings and {k} remissions"
        )
    ranges = _floats(parts[9 : 9 + n], "range")
    _floats(parts[10 + n : 10 + n + k], "remission")
    return ranges, 10 + n + k


def _laser_angles(config: FloatArray, n: int) -> FloatArray:
    return config[1] + config[3] * np.arange(n, dtype=float)


def _parse_robotlaser(parts: list[str]) -> _Parsed:
    config, n = _parse_laser_config(parts)
    ranges, tail_start = _parse_ranges_and_remissions(parts, n, 14)
    tail = _floats(parts[tail_start : tail_start + 12], "pose, velocity or timestamp")
    _floats(parts[tail_start + 13 : tail_start + 14], "logger_timestamp")
    _require_finite(tail, "pose, velocity or timestamp")
    return _Parsed(
        ranges=ranges,
        angles=_laser_angles(config, n),
        timestamp=float(tail[11]),
        odometry=tail[3:6].copy(),
        logged_pose=tail[0:3].copy(),
        max_range_m=float(config[4]),
    )


def _parse_rawlaser(parts: list[str]) -> _Parsed:
    config, n = _parse_laser_config(parts)
    ranges, tail_start = _parse_ranges_and_remissions(parts, n, 3)
    times = _floats([parts[tail_start], parts[tail_start + 2]], "timestamp")
    _require_finite(times, "timestamp")
    return _Parsed(
        ranges=ranges,
        angles=_laser_angles(config, n),
        timestamp=float(times[0]),
        odometry=None,
        logged_pose=None,
        max_range_m=float(config[4]),
    )


_PARSERS: dict[str, Callable[[list[str]], _Parsed]] = {
    "FLASER": _parse_flaser,
    "RLASER": _parse_flaser,
    "ROBOTLASER1": _parse_robotlaser,
    **{f"RAWLASER{i}": _parse_rawlaser for i in range(1, 5)},
}


def _parse_odom(parts: list[str]) -> tuple[float, float, float, float]:
    """``ODOM x y theta tv rv accel timestamp host logger_timestamp``: (timestamp, x, y, θ)."""
    if len(parts) < 8:
        raise _Malformed(f"{len(parts) - 1} fields, expected 9 (ODOM {_ODOM_FORMAT})")
    values = _floats(parts[1:8], "pose, velocity or timestamp")
    _require_finite(values, "pose, velocity or timestamp")
    return float(values[6]), float(values[0]), float(values[1]), float(values[2])


_ODOM_FORMAT = "x y theta tv rv accel timestamp host logger_timestamp"


def _interpolate_odometry(
    scans: list[LaserScan], odom: list[tuple[float, float, float, float]], before: list[int]
) -> int:
    """Set each scan's odometry to the ODOM stream at its timestamp (``before[k]``: how many
    readings precede scan k in the file); returns how many scans were interpolated."""
    n = 0
    for scan, k in zip(scans, before, strict=True):
        if k == 0 or k >= len(odom):
            continue
        (t0, *p0), (t1, *p1) = odom[k - 1], odom[k]
        t = scan.timestamp
        if not (t0 <= t <= t1) or t1 <= t0:
            continue  # out of time order: the scan keeps its own line's odometry
        f = (t - t0) / (t1 - t0)
        dth = math.remainder(p1[2] - p0[2], 2 * math.pi)
        theta = math.remainder(p0[2] + f * dth, 2 * math.pi)
        scan.odometry = np.array([p0[0] + f * (p1[0] - p0[0]), p0[1] + f * (p1[1] - p0[1]), theta])
        n += 1
    return n


def _out_of_order(times: list[float]) -> int:
    """How many stamps are earlier than the one before them."""
    return int(np.count_nonzero(np.diff(np.asarray(times, dtype=float)) < 0)) if times else 0


def read_carmen(
    path: str | Path,
    *,
    lenient: bool = False,
    max_range_m: float | None = None,
    interpolate_odometry: bool = True,
) -> ScanLog:
    """Read the laser scans of a CARMEN log (plain text or gzip, detected by its magic bytes).

    Returns a ``ScanLog`` whose scans are in file order with ``index`` 0, 1, …, ranges (n,) in
    metres, angles (n,) in radians, ``timestamp`` the message's ``timestamp`` field (seconds, as
    logged), ``logged_pose`` / ``odometry`` [x, y, theta] as logged where the message has them,
    and ``source`` = ``"path:line"``. ``max_range_m`` (m) overrides the range limit of
    FLASER/RLASER scans (see the module docstring for the default); ROBOTLASER1/RAWLASER scans use
    their own ``max_range`` field. NaN or infinite ranges are kept and counted in
    ``n_invalid_beams``. A malformed laser line raises ``InputFormatError`` naming the file and
    1-based line, or with ``lenient=True`` is skipped and counted in ``n_malformed_lines`` (an
    ``ODOM`` line too). A missing file or one without any laser message also raises
    ``InputFormatError``. ``interpolate_odometry``: each scan's odometry from the ODOM stream at
    its timestamp (see the module docstring); ``False``: the laser line's own odometry fields.
    """
    path = Path(path)
    if max_range_m is not None and not (math.isfinite(max_range_m) and max_range_m > 0):
        raise ValueError(f"max_range_m must be a positive finite number, got {max_range_m!r}")
    if not path.exists():
        raise InputFormatError(path, None, "file not found")
    if path.is_dir():
        raise InputFormatError(path, None, "is a directory, not a CARMEN log")

    param_max: dict[str, float] = {}
    scans: list[LaserScan] = []
    n_malformed = 0
    n_invalid = 0
    n_laser_lines = 0
    lineno = 0
    odom: list[tuple[float, float, float, float]] = []
    odom_before: list[int] = []  # per scan: ODOM readings before it in the file
    try:
        with open_text(path) as handle:
            for lineno, line in enumerate(handle, start=1):
                parts = line.split()
                if not parts:
                    continue
                kind = parts[0]
                parser = _PARSERS.get(kind)
                if kind == "ODOM":
                    try:
                        odom.append(_parse_odom(parts))
                    except _Malformed as exc:
                        if not lenient:
                            raise InputFormatError(
                                path, lineno, f"malformed ODOM line: {exc}"
                            ) from None
                        n_malformed += 1
                    continue
                if parser is None:
                    if kind == "PARAM" and len(parts) > 1 and parts[1] in _MAX_RANGE_PARAMS:
                        value = _param_value(parts)
                        if value is None:
                            if not lenient:
                                raise InputFormatError(
                                    path,
                                    lineno,
                                    f"PARAM {parts[1]}: value is not a positive number",
                                )
                            n_malformed += 1
                        else:
                            param_max[_MAX_RANGE_PARAMS[parts[1]]] = value
                    continue
                n_laser_lines += 1
                try:
                    parsed = parser(parts)
                except _Malformed as exc:
                    if not lenient:
                        raise InputFormatError(
                            path, lineno, f"malformed {kind} line: {exc}"
                        ) from None
                    n_malformed += 1
                    continue
                limit = parsed.max_range_m
                if limit is None:
                    limit = (
                        max_range_m
                        if max_range_m is not None
                        else param_max.get(kind, DEFAULT_SICK_MAX_RANGE_M)
                    )
                n_invalid += int(np.count_nonzero(~np.isfinite(parsed.ranges)))
                scans.append(
                    LaserScan(
                        ranges=parsed.ranges,
                        angles=parsed.angles,
                        timestamp=parsed.timestamp,
                        quality=None,
                        odometry=parsed.odometry,
                        logged_pose=parsed.logged_pose,
                        max_range_m=limit,
                        index=len(scans),
                        source=f"{path}:{lineno}",
                    )
                )
                odom_before.append(len(odom))
    except (OSError, EOFError, zlib.error) as exc:
        raise InputFormatError(path, lineno + 1, f"cannot read the file ({exc})") from None

    if n_laser_lines == 0:
        raise InputFormatError(path, None, "no laser scans (FLASER, ROBOTLASER1, RAWLASER*) found")
    if not scans:
        raise InputFormatError(
            path, None, f"no valid laser scans: all {n_laser_lines} laser lines are malformed"
        )
    n_interpolated = _interpolate_odometry(scans, odom, odom_before) if interpolate_odometry else 0
    return ScanLog(
        scans=scans,
        path=path,
        n_malformed_lines=n_malformed,
        n_invalid_beams=n_invalid,
        n_scans_out_of_order=_out_of_order([scan.timestamp for scan in scans]),
        n_odometry_readings=len(odom),
        n_odometry_out_of_order=_out_of_order([t for t, *_ in odom]),
        n_odometry_interpolated=n_interpolated,
    )


def _param_value(parts: list[str]) -> float | None:
    if len(parts) < 3:
        return None
    try:
        value = float(parts[2])
    except ValueError:
        return None
    return value if math.isfinite(value) and value > 0 else None
