"""IMU preintegration for the LIO back-end, on GTSAM's ``PreintegratedCombinedMeasurements``.

The IMU is in the LiDAR frame (the body of every state is the LiDAR), world z up, gravity
``(0, 0, −g)`` (``PreintegrationCombinedParams.MakeSharedU``). Samples are integrated zero-order
hold: sample k holds from its time to the next sample's, clipped to the integration window, so a
window that starts or ends between samples integrates the right fraction of a sample.
"""

from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np
from numpy.typing import NDArray

from adaptive_slam.errors import ConfigError
from adaptive_slam.sim.imu import ImuData, ImuNoise

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class ImuNoiseModel:
    """Continuous-time IMU densities the preintegration assumes (``ImuNoise`` units): the white
    noise densities multiplied by ``inflation`` (LIO-SAM inflates its IMU's datasheet values the
    same way, to cover vibration and the zero-order hold), the bias random walks by
    ``bias_walk_inflation`` (a separate knob: see ``LioConfig`` for what each choice did on the
    tuning drives); ``integration_sigma`` the position integration noise (GTSAM's
    integrationCovariance)."""

    acc_noise_density: float = ImuNoise.acc_noise_density
    gyro_noise_density: float = ImuNoise.gyro_noise_density
    acc_bias_random_walk: float = ImuNoise.acc_bias_random_walk
    gyro_bias_random_walk: float = ImuNoise.gyro_bias_random_walk
    inflation: float = 2.0
    bias_walk_inflation: float = 1.0
    integration_sigma: float = 1e-4

    def __post_init__(self) -> None:
        for key, value in vars(self).items():
            if not (np.isfinite(value) and value > 0):
                raise ConfigError(f"imu_noise.{key}={value!r}: must be a positive number")

    def params(self, gravity: float = 9.81) -> gtsam.PreintegrationCombinedParams:
        """GTSAM's combined preintegration parameters for these densities (z up)."""
        p = gtsam.PreintegrationCombinedParams.MakeSharedU(gravity)
        k2, b2 = self.inflation**2, self.bias_walk_inflation**2
        p.setAccelerometerCovariance(np.eye(3) * k2 * self.acc_noise_density**2)
        p.setGyroscopeCovariance(np.eye(3) * k2 * self.gyro_noise_density**2)
        p.setBiasAccCovariance(np.eye(3) * b2 * self.acc_bias_random_walk**2)
        p.setBiasOmegaCovariance(np.eye(3) * b2 * self.gyro_bias_random_walk**2)
        p.setIntegrationCovariance(np.eye(3) * self.integration_sigma**2)
        return p


def to_bias(acc_bias: FloatArray, gyro_bias: FloatArray) -> gtsam.imuBias.ConstantBias:
    """A GTSAM bias from accelerometer (3,) m/s² and gyroscope (3,) rad/s biases."""
    return gtsam.imuBias.ConstantBias(np.asarray(acc_bias, float), np.asarray(gyro_bias, float))


def integrate(
    pim: gtsam.PreintegratedCombinedMeasurements, imu: ImuData, t0: float, t1: float
) -> int:
    """Add the samples of ``imu`` over ``[t0, t1]`` to ``pim`` (zero-order hold, see the module
    docstring); the number of sample pieces integrated. Before the first sample the first one is
    held, after the last the last one."""
    if t1 <= t0:
        return 0
    times = imu.times
    k0 = max(int(np.searchsorted(times, t0, side="right")) - 1, 0)
    k1 = max(int(np.searchsorted(times, t1, side="left")), k0 + 1)
    n = 0
    for k in range(k0, min(k1, len(times))):
        start = t0 if k == k0 else times[k]
        end = t1 if k + 1 >= len(times) else min(times[k + 1], t1)
        dt = end - start
        if dt > 1e-9:
            pim.integrateMeasurement(imu.acc[k], imu.gyro[k], dt)
            n += 1
    return n


def preintegrate(
    params: gtsam.PreintegrationCombinedParams,
    imu: ImuData,
    t0: float,
    t1: float,
    bias: gtsam.imuBias.ConstantBias,
) -> gtsam.PreintegratedCombinedMeasurements:
    """The combined preintegrated measurement of ``imu`` over ``[t0, t1]`` about ``bias``."""
    pim = gtsam.PreintegratedCombinedMeasurements(params, bias)
    integrate(pim, imu, t0, t1)
    return pim


def predict_poses(
    params: gtsam.PreintegrationCombinedParams,
    imu: ImuData,
    state: gtsam.NavState,
    t_state: float,
    bias: gtsam.imuBias.ConstantBias,
    query: FloatArray,
) -> tuple[FloatArray, FloatArray]:
    """IMU-propagated poses (Q, 4, 4) and velocities (Q, 3) at the ascending times ``query``
    (≥ ``t_state``) from ``state`` at ``t_state``: one preintegration carried forward, predicted
    at each query time."""
    pim = gtsam.PreintegratedCombinedMeasurements(params, bias)
    poses = np.empty((len(query), 4, 4))
    vels = np.empty((len(query), 3))
    t = t_state
    for j, tq in enumerate(np.asarray(query, float)):
        integrate(pim, imu, t, float(tq))
        t = max(t, float(tq))
        nav = pim.predict(state, bias)
        poses[j] = nav.pose().matrix()
        vels[j] = nav.velocity()
    return poses, vels


def gravity_aligned_rotation(imu: ImuData, t0: float, t1: float) -> FloatArray:
    """A world-from-sensor rotation (3, 3) with zero yaw whose z axis is the mean specific force
    of ``imu`` over ``[t0, t1]`` (at rest or constant velocity: −gravity, i.e. up)."""
    sel = (imu.times >= t0) & (imu.times <= t1)
    f = imu.acc[sel].mean(axis=0) if sel.any() else imu.acc[0]
    up = f / np.linalg.norm(f)  # sensor-frame up
    # roll / pitch of the sensor from the up vector (yaw free, set to 0)
    roll = np.arctan2(up[1], up[2])
    pitch = np.arctan2(-up[0], np.hypot(up[1], up[2]))
    cr, sr, cp, sp = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch)
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    out: FloatArray = ry @ rx
    return out
