"""Freiburg SLAM-benchmark relations files (Kümmerle et al. 2009).

One relation a line, white-space separated: ``t1 t2 x y z roll pitch yaw`` — the pose of the
scan taken at time ``t2`` expressed in the frame of the scan taken at ``t1`` (times in seconds,
x, y, z in metres, angles in radians). The planar reader keeps x, y and yaw; z, roll and pitch are
read (they must be numbers) and dropped, and written back as 0. Blank lines and ``#`` comments are
skipped.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from adaptive_slam.atomic import atomic_open
from adaptive_slam.datasets.carmen import checked_text
from adaptive_slam.errors import InputFormatError


@dataclass
class Relations:
    """Relative-pose constraints: ``t1``, ``t2`` (N,) in s, ``delta`` (N, 3) as [x, y, yaw]."""

    t1: NDArray[np.float64]
    t2: NDArray[np.float64]
    delta: NDArray[np.float64]

    def __post_init__(self) -> None:
        self.t1 = np.asarray(self.t1, dtype=float).reshape(-1)
        self.t2 = np.asarray(self.t2, dtype=float).reshape(-1)
        self.delta = np.asarray(self.delta, dtype=float).reshape(-1, 3)
        if not len(self.t1) == len(self.t2) == len(self.delta):
            raise ValueError(
                f"relations: {len(self.t1)} t1, {len(self.t2)} t2 and {len(self.delta)} deltas"
            )

    def __len__(self) -> int:
        return len(self.t1)


def read_relations(path: str | Path) -> Relations:
    """Read a ``.relations`` file (8 numbers a line, see the module docstring) into ``Relations``.

    Raises ``InputFormatError`` naming the file and 1-based line for a line without exactly 8
    numbers or with a NaN / infinite value, and naming the file for a missing or empty file.
    """
    path = Path(path)
    if not path.is_file():
        raise InputFormatError(path, None, "file not found")
    rows: list[list[float]] = []
    with checked_text(path) as handle:
        for lineno, line in enumerate(handle, start=1):
            text = line.strip()
            if not text or text.startswith("#"):
                continue
            tokens = text.split()
            if len(tokens) != 8:
                raise InputFormatError(
                    path, lineno, f"{len(tokens)} fields, expected 8 (t1 t2 x y z roll pitch yaw)"
                )
            try:
                values = [float(token) for token in tokens]
            except ValueError as exc:
                raise InputFormatError(path, lineno, f"non-numeric value ({exc})") from None
            if not all(np.isfinite(values)):
                raise InputFormatError(path, lineno, "NaN or infinite value")
            rows.append(values)
    if not rows:
        raise InputFormatError(path, None, "no relations in file")
    table = np.asarray(rows, dtype=float)
    return Relations(t1=table[:, 0], t2=table[:, 1], delta=table[:, [2, 3, 7]])


def write_relations(path: str | Path, relations: Relations) -> None:
    """Write ``relations`` as ``t1 t2 x y 0 0 0 yaw`` lines, atomically.

    Every number is written in Python's shortest round-trip form, so ``read_relations`` gives back
    exactly the same arrays.
    """
    with atomic_open(path) as handle:
        rows = zip(
            relations.t1.tolist(), relations.t2.tolist(), relations.delta.tolist(), strict=True
        )
        for t1, t2, (x, y, yaw) in rows:
            handle.write(f"{t1!r} {t2!r} {x!r} {y!r} 0.0 0.0 0.0 {yaw!r}\n")
