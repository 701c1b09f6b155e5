"""A smooth, twice-differentiable pose trajectory through noisy sampled poses (a drive's truth).

Recorded trajectories such as the KITTI ground truth are sampled at 10 Hz and noisy at the
centimetre level; differentiated twice they give accelerations of tens of m/s². ``PoseSpline``
fits scipy's cubic smoothing splines (``scipy.interpolate.make_smoothing_spline``, penalty
``lam · ∫ f''²``) to the three position coordinates and to the yaw (unwrapped), pitch and roll of
``R = Rz(yaw) · Ry(pitch) · Rx(roll)`` (scipy ``Rotation`` intrinsic ``'ZYX'``), so position,
velocity, acceleration, attitude and angular velocity are continuous and consistent with one
another: the IMU simulated from it measures exactly the motion the LiDAR sweeps are cast along.
The angular velocity follows from the Euler rates in closed form (written here: scipy's
``RotationSpline`` interpolates every noisy key exactly and has no smoothing), ``ω_world =
ẏaw · e_z + ṗitch · Rz e_y + ṙoll · Rz Ry e_x``. Euler angles are singular at pitch ±90°, which
no road vehicle reaches. Frames: world-from-sensor poses, world z up; times in seconds.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.interpolate import BSpline, make_smoothing_spline
from scipy.spatial.transform import Rotation

from adaptive_slam.errors import ConfigError

FloatArray = NDArray[np.float64]

#: Default smoothing of the position splines [s³·m⁻¹-scaled penalty weight]: on the KITTI ground
#: truth (sequences 00–05) it leaves 0.8–2.2 cm RMS residuals (28 cm at the largest jump of the
#: recorded poses, on 00) and accelerations below 5.4 m/s².
POSITION_LAM = 0.05
#: Default smoothing of the yaw / pitch / roll splines: residuals 0.05–0.11° RMS.
ROTATION_LAM = 1.0e-3


@dataclass(eq=False)
class PoseSpline:
    """Smoothed poses over ``times`` (the knots' time span): see the module docstring.

    ``position`` three cubic splines (x, y, z), ``euler`` three (yaw, pitch, roll) in radians.
    Use ``PoseSpline.fit``. Times outside ``[times[0], times[-1]]`` extrapolate the end pieces.
    """

    times: FloatArray
    position: tuple[BSpline, BSpline, BSpline]
    euler: tuple[BSpline, BSpline, BSpline]

    @classmethod
    def fit(
        cls,
        times: ArrayLike,
        poses: ArrayLike,
        position_lam: float = POSITION_LAM,
        rotation_lam: float = ROTATION_LAM,
    ) -> PoseSpline:
        """Fit the splines to poses (N, 4, 4) at strictly increasing ``times`` (N,), N ≥ 5."""
        t = np.asarray(times, dtype=np.float64).reshape(-1)
        p = np.asarray(poses, dtype=np.float64)
        if p.shape != (len(t), 4, 4):
            raise ConfigError(f"poses have shape {p.shape}; expected ({len(t)}, 4, 4)")
        if len(t) < 5:
            raise ConfigError(f"a pose spline needs at least 5 poses, got {len(t)}")
        if np.any(np.diff(t) <= 0):
            raise ConfigError("pose times must increase strictly")
        for key, lam in (("position_lam", position_lam), ("rotation_lam", rotation_lam)):
            if not (np.isfinite(lam) and lam > 0):
                raise ConfigError(f"{key} must be a positive number, got {lam!r}")
        eul = Rotation.from_matrix(p[:, :3, :3]).as_euler("ZYX")
        eul[:, 0] = np.unwrap(eul[:, 0])
        pos = tuple(make_smoothing_spline(t, p[:, k, 3], lam=position_lam) for k in range(3))
        rot = tuple(make_smoothing_spline(t, eul[:, k], lam=rotation_lam) for k in range(3))
        return cls(t, pos, rot)

    def _pos(self, t: FloatArray, nu: int) -> FloatArray:
        return np.column_stack([s(t, nu) for s in self.position])

    def _eul(self, t: FloatArray, nu: int) -> FloatArray:
        return np.column_stack([s(t, nu) for s in self.euler])

    def pose_at(self, t: ArrayLike) -> FloatArray:
        """World-from-sensor poses (K, 4, 4) at times (K,); a scalar time gives one (4, 4)."""
        tt = np.atleast_1d(np.asarray(t, dtype=np.float64))
        out = np.tile(np.eye(4), (len(tt), 1, 1))
        out[:, :3, :3] = Rotation.from_euler("ZYX", self._eul(tt, 0)).as_matrix()
        out[:, :3, 3] = self._pos(tt, 0)
        return out[0] if np.ndim(t) == 0 else out

    def velocity_at(self, t: ArrayLike) -> FloatArray:
        """World-frame velocity (K, 3) [m/s]."""
        return self._pos(np.atleast_1d(np.asarray(t, dtype=np.float64)), 1)

    def acceleration_at(self, t: ArrayLike) -> FloatArray:
        """World-frame acceleration (K, 3) [m/s²], gravity not included."""
        return self._pos(np.atleast_1d(np.asarray(t, dtype=np.float64)), 2)

    def angular_velocity_at(self, t: ArrayLike) -> FloatArray:
        """World-frame angular velocity (K, 3) [rad/s], ``Ṙ Rᵀ = [ω]×``."""
        tt = np.atleast_1d(np.asarray(t, dtype=np.float64))
        yaw, pitch, _ = self._eul(tt, 0).T
        d_yaw, d_pitch, d_roll = self._eul(tt, 1).T
        cy, sy, cp, sp = np.cos(yaw), np.sin(yaw), np.cos(pitch), np.sin(pitch)
        return np.column_stack(
            [
                -sy * d_pitch + cy * cp * d_roll,
                cy * d_pitch + sy * cp * d_roll,
                d_yaw - sp * d_roll,
            ]
        )

    def window(self, t0: float, t1: float) -> PoseSpline:
        """The same motion with ``times`` ``[t0, t1]`` (e.g. the span an IMU should cover)."""
        return PoseSpline(np.array([t0, t1], dtype=np.float64), self.position, self.euler)
