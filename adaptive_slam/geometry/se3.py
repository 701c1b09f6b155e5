"""SE(3) helpers on 4×4 homogeneous matrices (float64).

One pose type for 3D: a ``(4, 4)`` array ``T`` mapping points of the child frame into the parent
frame, ``p_parent = R p_child + t``; stacks are ``(N, 4, 4)``. Rotations use scipy's ``Rotation``;
yaw/pitch/roll are the intrinsic Z-Y-X angles (``Rotation.from_euler("ZYX", [yaw, pitch, roll])``).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

FloatArray = NDArray[np.float64]


def make_pose(rotation: ArrayLike, translation: ArrayLike) -> FloatArray:
    """4×4 pose from a 3×3 rotation matrix and a 3-vector (or stacks of them)."""
    r = np.asarray(rotation, dtype=np.float64)
    t = np.asarray(translation, dtype=np.float64)
    out = np.zeros((*r.shape[:-2], 4, 4))
    out[..., :3, :3] = r
    out[..., :3, 3] = t
    out[..., 3, 3] = 1.0
    return out


def from_xyz_ypr(
    xyz: ArrayLike, yaw: ArrayLike, pitch: ArrayLike = 0.0, roll: ArrayLike = 0.0
) -> FloatArray:
    """Pose(s) from position (…, 3) and yaw/pitch/roll in radians (broadcast)."""
    xyz = np.asarray(xyz, dtype=np.float64)
    yaw, pitch, roll = np.broadcast_arrays(
        np.asarray(yaw, float), np.asarray(pitch, float), np.asarray(roll, float)
    )
    angles = np.stack([yaw, pitch, roll], axis=-1).reshape(-1, 3)
    rot = Rotation.from_euler("ZYX", angles).as_matrix().reshape(*yaw.shape, 3, 3)
    return make_pose(rot, xyz)


def ypr(pose: ArrayLike) -> FloatArray:
    """Yaw, pitch, roll (radians) of pose(s) (…, 4, 4) → (…, 3)."""
    T = np.asarray(pose, dtype=np.float64)
    rot = T[..., :3, :3].reshape(-1, 3, 3)
    return Rotation.from_matrix(rot).as_euler("ZYX").reshape(*T.shape[:-2], 3)


def inverse(pose: ArrayLike) -> FloatArray:
    """Inverse of pose(s) (…, 4, 4)."""
    T = np.asarray(pose, dtype=np.float64)
    r_t = np.swapaxes(T[..., :3, :3], -1, -2)
    return make_pose(r_t, -np.einsum("...ij,...j->...i", r_t, T[..., :3, 3]))


def between(a: ArrayLike, b: ArrayLike) -> FloatArray:
    """Relative pose a⁻¹ b (pose of b in the frame of a)."""
    return inverse(a) @ np.asarray(b, dtype=np.float64)


def transform_points(pose: ArrayLike, points: ArrayLike) -> FloatArray:
    """Points (N, 3) of the child frame expressed in the parent frame."""
    T = np.asarray(pose, dtype=np.float64)
    p = np.asarray(points, dtype=np.float64)
    return p @ T[:3, :3].T + T[:3, 3]


def exp_se3(xi: ArrayLike) -> FloatArray:
    """Pose from a twist ``[ω; v]`` (rotation vector first), small-step composition
    ``T = [Exp(ω), v]`` as used for ICP increments (rotation first, as the racing paper's ξ)."""
    x = np.asarray(xi, dtype=np.float64)
    return make_pose(Rotation.from_rotvec(x[:3]).as_matrix(), x[3:6])


def translation_error(a: ArrayLike, b: ArrayLike) -> float:
    """Euclidean distance between the positions of two poses."""
    return float(np.linalg.norm(np.asarray(a)[:3, 3] - np.asarray(b)[:3, 3]))


def rotation_error_rad(a: ArrayLike, b: ArrayLike) -> float:
    """Angle of the relative rotation between two poses (radians)."""
    rel = between(a, b)[:3, :3]
    return float(np.linalg.norm(Rotation.from_matrix(rel).as_rotvec()))


def interpolate(times: ArrayLike, poses: ArrayLike, query: ArrayLike) -> FloatArray:
    """Poses at ``query`` times: linear in position, slerp in rotation; clamps outside the range.
    ``times`` must be strictly increasing."""
    from scipy.spatial.transform import Slerp

    t = np.asarray(times, dtype=np.float64)
    T = np.asarray(poses, dtype=np.float64)
    q = np.clip(np.asarray(query, dtype=np.float64), t[0], t[-1])
    slerp = Slerp(t, Rotation.from_matrix(T[:, :3, :3]))
    rot = slerp(np.atleast_1d(q)).as_matrix()
    pos = np.stack([np.interp(np.atleast_1d(q), t, T[:, i, 3]) for i in range(3)], axis=-1)
    out = make_pose(rot, pos)
    return out[0] if np.ndim(query) == 0 else out
