"""SE(2) helpers on the project's one planar pose type: a float array ``[x, y, theta]``.

Units: metres and radians. ``compose(a, b)`` is ``a ⊕ b`` (b expressed in a's frame), ``between(a,
b)``
is ``a⁻¹ ⊕ b`` (the pose of b in a's frame), as in GTSAM's ``Pose2.between``.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]


def wrap_angle(theta: ArrayLike) -> FloatArray:
    """Wrap angles (radians) to [-pi, pi)."""
    return np.asarray((np.asarray(theta, dtype=float) + np.pi) % (2.0 * np.pi) - np.pi)


def _wrap(theta: float) -> float:
    """``wrap_angle`` of one angle on Python floats: the same remainder (numpy's ``%`` and
    Python's both take C's fmod and move a result of the divisor's opposite sign by one divisor),
    bit for bit, without the array round trip."""
    return (theta + math.pi) % (2.0 * math.pi) - math.pi


def _xyt(p: ArrayLike) -> tuple[float, float, float]:
    """The three components of a pose as Python floats (the same values as numpy's scalars)."""
    if type(p) is np.ndarray and p.dtype == np.float64 and p.shape == (3,):
        x, y, t = p.tolist()  # the fast path: a pose array, the common case
        return x, y, t
    x, y, t = np.asarray(p, dtype=float).reshape(3).tolist()
    return x, y, t


def pose(x: float, y: float, theta: float) -> FloatArray:
    """Build a pose ``[x, y, theta]`` with the angle wrapped."""
    if type(theta) is float or type(theta) is np.float64:
        return np.array([x, y, _wrap(float(theta))], dtype=float)
    return np.array([x, y, float(wrap_angle(theta))], dtype=float)


def rotation(theta: float) -> FloatArray:
    """2×2 rotation matrix of angle ``theta`` (radians)."""
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s], [s, c]])


def to_matrix(p: ArrayLike) -> FloatArray:
    """3×3 homogeneous matrix of pose ``p``."""
    x, y, theta = np.asarray(p, dtype=float)
    m = np.eye(3)
    m[:2, :2] = rotation(theta)
    m[:2, 2] = (x, y)
    return m


def from_matrix(m: ArrayLike) -> FloatArray:
    """Pose of a 3×3 homogeneous matrix (the rotation block is read by atan2)."""
    m = np.asarray(m, dtype=float)
    return pose(m[0, 2], m[1, 2], float(np.arctan2(m[1, 0], m[0, 0])))


# compose / inverse / between run tens of thousands of times per log on single poses: they work
# on Python floats (IEEE double arithmetic, the same as numpy's float64 scalars) with numpy's own
# cos and sin, so the results are bit for bit those of the array versions, at a fraction of the
# per-call cost


def _compose(
    ax: float, ay: float, at: float, bx: float, by: float, bt: float
) -> tuple[float, float, float]:
    c, s = float(np.cos(at)), float(np.sin(at))
    return ax + c * bx - s * by, ay + s * bx + c * by, _wrap(at + bt)


def _inverse(ax: float, ay: float, at: float) -> tuple[float, float, float]:
    c, s = float(np.cos(at)), float(np.sin(at))
    return -c * ax - s * ay, s * ax - c * ay, _wrap(-at)


def compose(a: ArrayLike, b: ArrayLike) -> FloatArray:
    """``a ⊕ b``: pose b given in the frame of a, expressed in a's parent frame."""
    return np.array(_compose(*_xyt(a), *_xyt(b)))


def inverse(a: ArrayLike) -> FloatArray:
    """``a⁻¹``."""
    return np.array(_inverse(*_xyt(a)))


def between(a: ArrayLike, b: ArrayLike) -> FloatArray:
    """``a⁻¹ ⊕ b``: the pose of b in the frame of a."""
    return np.array(_compose(*_inverse(*_xyt(a)), *_xyt(b)))


def transform_points(p: ArrayLike, points: ArrayLike) -> FloatArray:
    """Apply pose ``p`` to points of shape (N, 2): ``R·q + t``."""
    x, y, theta = np.asarray(p, dtype=float)
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    c, s = np.cos(theta), np.sin(theta)
    out = np.empty_like(pts)
    out[:, 0] = c * pts[:, 0] - s * pts[:, 1] + x
    out[:, 1] = s * pts[:, 0] + c * pts[:, 1] + y
    return out


def compose_many(a: FloatArray, b: FloatArray) -> FloatArray:
    """Row-wise ``a[i] ⊕ b[i]`` for arrays of shape (N, 3)."""
    c, s = np.cos(a[:, 2]), np.sin(a[:, 2])
    out = np.empty_like(a)
    out[:, 0] = a[:, 0] + c * b[:, 0] - s * b[:, 1]
    out[:, 1] = a[:, 1] + s * b[:, 0] + c * b[:, 1]
    out[:, 2] = wrap_angle(a[:, 2] + b[:, 2])
    return out


def between_many(a: FloatArray, b: FloatArray) -> FloatArray:
    """Row-wise ``a[i]⁻¹ ⊕ b[i]`` for arrays of shape (N, 3)."""
    c, s = np.cos(a[:, 2]), np.sin(a[:, 2])
    dx, dy = b[:, 0] - a[:, 0], b[:, 1] - a[:, 1]
    out = np.empty_like(a)
    out[:, 0] = c * dx + s * dy
    out[:, 1] = -s * dx + c * dy
    out[:, 2] = wrap_angle(b[:, 2] - a[:, 2])
    return out
