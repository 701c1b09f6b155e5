"""A wheel-speed sensor on a simulated ``Drive``: the car's speed over ground as its wheels
report it, with a tyre-radius scale error, longitudinal slip and white noise.

Model, at ``rate_hz`` samples over the drive (z up, v the true planar speed, a its rate of
change along the path):

    v_wheel = (1 + ε) · v · (1 + a / (g · C_x)) + n,   n ~ N(0, σ²)

- ``ε`` ~ N(0, ``scale_std``²), drawn once per drive: the rolling radius differs from the
  nominal one (pressure, wear, temperature; 0.5 % is a typical uncalibrated spread);
- ``a / (g · C_x)``: the longitudinal slip ratio of the wheels the speed is averaged over, in
  the linear region of the tyre's force–slip curve (``C_x`` the normalised slip stiffness,
  force/load per unit slip; 15 is a race tyre's order: 8 m/s² of traction gives 5.4 % slip and
  15 m/s² of braking −10 %), positive when driving, negative when braking;
- ``n``: white noise of ``noise_std`` m/s per sample (tooth-count quantisation at 100 Hz).

Ground truth enters only through the simulated measurement, as it does for the IMU.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from adaptive_slam.errors import ConfigError
from adaptive_slam.sim.vehicle import Drive

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class WheelSpeedNoise:
    """Error model of :func:`simulate_wheel_speed` (see the module docstring)."""

    scale_std: float = 5e-3
    slip_stiffness: float = 15.0
    noise_std: float = 0.05
    gravity: float = 9.81

    def validate(self) -> None:
        """Raise ``ConfigError`` naming the first bad field (``slip_stiffness`` 0 = no slip)."""
        for key, value in vars(self).items():
            if not (np.isfinite(value) and value >= 0):
                raise ConfigError(
                    f"WheelSpeedNoise.{key} must be a finite number >= 0, got {value!r}"
                )

    @classmethod
    def noiseless(cls) -> WheelSpeedNoise:
        """A perfect sensor: no scale error, no slip, no noise."""
        return cls(0.0, 0.0, 0.0)


@dataclass(eq=False)
class WheelSpeedData:
    """Samples: ``times`` (K,) s and ``speed`` (K,) m/s; ``scale`` the drawn 1 + ε."""

    times: FloatArray
    speed: FloatArray
    scale: float


def simulate_wheel_speed(
    drive: Drive,
    rate_hz: float = 100.0,
    noise: WheelSpeedNoise | None = None,
    rng: np.random.Generator | None = None,
) -> WheelSpeedData:
    """Sample the wheel-speed sensor over ``[drive.times[0], drive.times[-1]]``."""
    noise = WheelSpeedNoise() if noise is None else noise
    noise.validate()
    if not (np.isfinite(rate_hz) and rate_hz > 0):
        raise ConfigError(f"rate_hz must be a positive number, got {rate_hz!r}")
    rng = np.random.default_rng(0) if rng is None else rng
    t0, t1 = float(drive.times[0]), float(drive.times[-1])
    n = int(np.floor((t1 - t0) * rate_hz + 1e-9)) + 1
    times = t0 + np.arange(n) / rate_hz
    vel = drive.velocity_at(times)[:, :2]
    speed = np.linalg.norm(vel, axis=1)
    acc = drive.acceleration_at(times)[:, :2]
    # the rate of change of the planar speed: acceleration along the velocity
    unit = np.divide(vel, speed[:, None], out=np.zeros_like(vel), where=speed[:, None] > 1e-9)
    a_long = np.einsum("ij,ij->i", acc, unit)
    slip = (
        a_long / (noise.gravity * noise.slip_stiffness) if noise.slip_stiffness > 0 else np.zeros(n)
    )
    scale = 1.0 + float(rng.standard_normal()) * noise.scale_std
    measured = scale * speed * (1.0 + slip) + rng.standard_normal(n) * noise.noise_std
    return WheelSpeedData(times, np.maximum(measured, 0.0), scale)
