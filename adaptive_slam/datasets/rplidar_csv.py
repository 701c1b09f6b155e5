"""Reader for RPLIDAR-style CSV scans (one row per beam).

Columns, comma separated, in this order when the file has no header::

    angle_deg,distance_mm,quality[,scan_id]

* ``angle_deg``: beam angle in degrees, **clockwise**, as the RPLIDAR SDK reports it (0–360). It is
  converted to the project's counter-clockwise radians: ``angle_rad = -deg2rad(angle_deg)``, wrapped
  to [-π, π).
* ``distance_mm``: range in millimetres, as the SDK reports it; 0 means "no return" and is kept as 0
  (the SLAM's range filter drops it). NaN / infinite distances are kept too and counted in
  ``ScanLog.n_invalid_beams``; a negative distance is a malformed row.
* ``quality``: the SDK's per-beam quality, 0–255, kept in ``LaserScan.quality``.
* ``scan_id`` (optional): with it the file holds several scans; each run of consecutive rows with
  the same id is one scan, the scans in file order (an id that comes back after another one starts
  a new scan). Without it the whole file is one scan.

The header is optional. A header row (recognised by a non-numeric first field) names the columns, in
any order: ``angle`` (or ``angle_deg``; degrees), ``distance`` (or ``distance_mm``; millimetres) or
``distance_m`` (metres), ``quality`` and ``scan_id``; ``angle`` and ``distance`` are required, a
file without ``quality`` gets ``quality=None``. Names are case-insensitive. Blank lines and lines
starting with ``#`` are skipped. Beams keep their file order. Every scan has ``max_range_m = 12.0``
(RPLIDAR A1) and, lacking times in the format, ``timestamp`` = its scan index (s).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from adaptive_slam.datasets.carmen import checked_text
from adaptive_slam.datasets.log import ScanLog
from adaptive_slam.datasets.scan import LaserScan
from adaptive_slam.errors import InputFormatError
from adaptive_slam.geometry.se2 import wrap_angle

RPLIDAR_MAX_RANGE_M = 12.0
"""Range limit (m) of an RPLIDAR A1, given to every scan read here."""

_COLUMN_NAMES = {
    "angle": ("angle", 1.0),
    "angle_deg": ("angle", 1.0),
    "distance": ("distance", 1e-3),
    "distance_mm": ("distance", 1e-3),
    "distance_m": ("distance", 1.0),
    "quality": ("quality", 1.0),
    "scan_id": ("scan_id", 1.0),
}


@dataclass
class _Layout:
    """Column index of each field (``None``: absent) and the factor that turns distance into m."""

    angle: int
    distance: int
    quality: int | None
    scan_id: int | None
    width: int
    distance_scale: float = 1e-3


@dataclass
class _Rows:
    """The beams of one scan while reading."""

    first_line: int
    angles_deg: list[float] = field(default_factory=list)
    distances: list[float] = field(default_factory=list)
    qualities: list[float] = field(default_factory=list)


def _header_layout(path: Path, lineno: int, fields: list[str]) -> _Layout:
    index: dict[str, int] = {}
    scale = 1e-3
    for i, raw in enumerate(fields):
        name = raw.strip().lower()
        if name not in _COLUMN_NAMES:
            raise InputFormatError(
                path,
                lineno,
                f"unknown column {raw.strip()!r} in header; expected angle[_deg], "
                "distance[_mm|_m], quality, scan_id",
            )
        key, factor = _COLUMN_NAMES[name]
        if key in index:
            raise InputFormatError(path, lineno, f"column {key!r} named twice in header")
        index[key] = i
        if key == "distance":
            scale = factor
    for required in ("angle", "distance"):
        if required not in index:
            raise InputFormatError(path, lineno, f"header has no {required!r} column")
    return _Layout(
        angle=index["angle"],
        distance=index["distance"],
        quality=index.get("quality"),
        scan_id=index.get("scan_id"),
        width=len(fields),
        distance_scale=scale,
    )


def _default_layout(path: Path, lineno: int, width: int) -> _Layout:
    if width not in (3, 4):
        raise InputFormatError(
            path,
            lineno,
            f"{width} columns, expected 3 or 4 (angle_deg,distance_mm,quality[,scan_id])",
        )
    return _Layout(angle=0, distance=1, quality=2, scan_id=3 if width == 4 else None, width=width)


def _is_header(fields: list[str]) -> bool:
    try:
        float(fields[0])
    except ValueError:
        return True
    return False


def _parse_row(fields: list[str], layout: _Layout) -> tuple[float, float, float, str | None]:
    """Angle (deg), distance (m), quality and scan id of one row; ValueError names the problem."""
    if len(fields) != layout.width:
        raise ValueError(f"{len(fields)} columns, expected {layout.width}")
    names = ("angle", "distance", "quality")
    columns = (layout.angle, layout.distance, layout.quality)
    values: list[float] = []
    for name, column in zip(names, columns, strict=True):
        if column is None:
            values.append(math.nan)
            continue
        text = fields[column].strip()
        try:
            values.append(float(text))
        except ValueError:
            raise ValueError(f"non-numeric {name} {text!r}") from None
    angle, distance, quality = values
    if not math.isfinite(angle):
        raise ValueError(f"NaN or infinite angle {angle!r}")
    if distance < 0:
        raise ValueError(f"negative distance {distance!r}")
    if layout.quality is not None and not 0 <= quality <= 255:
        raise ValueError(f"quality {quality!r} outside 0–255")
    scan_id = fields[layout.scan_id].strip() if layout.scan_id is not None else None
    if scan_id == "":
        raise ValueError("empty scan_id")
    return angle, distance * layout.distance_scale, quality, scan_id


def read_rplidar_csv(path: str | Path, *, lenient: bool = False) -> ScanLog:
    """Read an RPLIDAR-style CSV file (columns in the module docstring) into one or more scans.

    Each scan has ranges (n,) in metres, angles (n,) in counter-clockwise radians in [-π, π),
    quality (n,) 0–255 (or ``None`` without a quality column), ``timestamp`` = scan index,
    ``max_range_m`` = 12.0 and ``source`` = ``"path:first_line"``. A malformed row (wrong column
    count, non-numeric value, negative distance, quality outside 0–255) raises ``InputFormatError``
    naming file and line, or with ``lenient=True`` is skipped and counted in ``n_malformed_lines``.
    A missing file or one without rows raises ``InputFormatError``.
    """
    path = Path(path)
    if not path.exists():
        raise InputFormatError(path, None, "file not found")
    if path.is_dir():
        raise InputFormatError(path, None, "is a directory, not a CSV file")

    layout: _Layout | None = None
    groups: list[_Rows] = []
    current_id: str | None = None
    n_malformed = 0
    n_rows = 0
    with checked_text(path) as handle:
        for lineno, line in enumerate(handle, start=1):
            text = line.strip()
            if not text or text.startswith("#"):
                continue
            fields = text.split(",")
            if layout is None:
                if _is_header(fields):
                    layout = _header_layout(path, lineno, fields)
                    continue
                layout = _default_layout(path, lineno, len(fields))
            n_rows += 1
            try:
                angle, distance, quality, scan_id = _parse_row(fields, layout)
            except ValueError as exc:
                if not lenient:
                    raise InputFormatError(path, lineno, f"malformed row: {exc}") from None
                n_malformed += 1
                continue
            if not groups or scan_id != current_id:
                groups.append(_Rows(first_line=lineno))
                current_id = scan_id
            rows = groups[-1]
            rows.angles_deg.append(angle)
            rows.distances.append(distance)
            rows.qualities.append(quality)

    if n_rows == 0:
        raise InputFormatError(path, None, "no data rows (angle_deg,distance_mm,quality[,scan_id])")
    if not groups:
        raise InputFormatError(path, None, f"no valid rows: all {n_rows} rows are malformed")
    has_quality = layout is not None and layout.quality is not None
    scans: list[LaserScan] = []
    n_invalid = 0
    for index, rows in enumerate(groups):
        ranges = np.array(rows.distances, dtype=float)
        n_invalid += int(np.count_nonzero(~np.isfinite(ranges)))
        scans.append(
            LaserScan(
                ranges=ranges,
                angles=wrap_angle(-np.deg2rad(np.array(rows.angles_deg, dtype=float))),
                timestamp=float(index),
                quality=np.array(rows.qualities, dtype=float) if has_quality else None,
                max_range_m=RPLIDAR_MAX_RANGE_M,
                index=index,
                source=f"{path}:{rows.first_line}",
            )
        )
    return ScanLog(scans=scans, path=path, n_malformed_lines=n_malformed, n_invalid_beams=n_invalid)


def read_rplidar_folder(folder: str | Path, *, lenient: bool = False) -> ScanLog:
    """Read every ``*.csv`` in ``folder``, sorted by file name, as one scan per file.

    Scan ``i`` (the i-th file) gets ``index = i`` and ``timestamp = float(i)``; the other fields are
    as in ``read_rplidar_csv`` (``lenient`` is passed on; the counts are summed). A file holding
    several scans (several ``scan_id`` runs), a missing folder or one without CSV files raises
    ``InputFormatError``.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise InputFormatError(folder, None, "folder not found")
    files = sorted(p for p in folder.glob("*.csv") if p.is_file())
    if not files:
        raise InputFormatError(folder, None, "no *.csv files in folder")
    scans: list[LaserScan] = []
    n_malformed = 0
    n_invalid = 0
    for index, file in enumerate(files):
        log = read_rplidar_csv(file, lenient=lenient)
        if len(log.scans) != 1:
            raise InputFormatError(
                file, None, f"holds {len(log.scans)} scans; a scan folder needs one scan per file"
            )
        scan = log.scans[0]
        scan.index = index
        scan.timestamp = float(index)
        scans.append(scan)
        n_malformed += log.n_malformed_lines
        n_invalid += log.n_invalid_beams
    return ScanLog(
        scans=scans, path=folder, n_malformed_lines=n_malformed, n_invalid_beams=n_invalid
    )
