"""A MEMS IMU rigidly mounted at the LiDAR of a simulated ``Drive``: specific force and turn rate.

Ground truth comes from the drive's continuous-time motion (``Drive.acceleration_at``,
``angular_velocity_at``, ``pose_at``, all in the world frame, z up). The accelerometer measures the
specific force in the sensor frame, ``f = Rᵀ (a − g)`` with ``g = (0, 0, −gravity)`` — a car at
rest reads ``(0, 0, +9.81)`` — and the gyroscope ``ω_body = Rᵀ ω_world``. The error model is the
continuous-time one of Kalibr / the EuRoC data sets: white noise of density σ (per √Hz) sampled at
``rate_hz`` has standard deviation ``σ √rate_hz``, and each bias is a random walk whose increment
over one sample has standard deviation ``σ_b √Δt``, starting from a zero-mean Gaussian bias.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from adaptive_slam.atomic import atomic_open
from adaptive_slam.errors import ConfigError, InputFormatError

FloatArray = NDArray[np.float64]


class Motion(Protocol):
    """What ``simulate_imu`` needs of a motion: ``times`` (its first and last entries bound the
    samples) and world-frame ``pose_at`` (K, 4, 4), ``acceleration_at`` (K, 3) without gravity and
    ``angular_velocity_at`` (K, 3) at times (K,) — a ``sim.vehicle.Drive`` or a
    ``sim.pose_spline.PoseSpline``."""

    times: FloatArray

    def pose_at(self, t: ArrayLike) -> FloatArray: ...

    def acceleration_at(self, t: ArrayLike) -> FloatArray: ...

    def angular_velocity_at(self, t: ArrayLike) -> FloatArray: ...


IMU_CSV_COLUMNS = (
    "t_s",
    "acc_x",
    "acc_y",
    "acc_z",
    "gyro_x",
    "gyro_y",
    "gyro_z",
    "acc_bias_x",
    "acc_bias_y",
    "acc_bias_z",
    "gyro_bias_x",
    "gyro_bias_y",
    "gyro_bias_z",
)


@dataclass(frozen=True)
class ImuNoise:
    """IMU error densities (continuous time) and the spread of the turn-on biases.

    ``acc_noise_density`` [m/s²/√Hz] and ``gyro_noise_density`` [rad/s/√Hz] are the white-noise
    densities; ``acc_bias_random_walk`` [m/s³/√Hz] and ``gyro_bias_random_walk`` [rad/s²/√Hz] the
    bias random-walk densities; ``acc_bias_init_std`` [m/s²] and ``gyro_bias_init_std`` [rad/s]
    the per-axis standard deviations of the initial biases. The defaults are the Kalibr / EuRoC
    values of the ADIS16448 automotive-grade MEMS IMU (2.0e-3, 1.6968e-4, 3.0e-3, 1.9393e-5); the
    initial bias spreads (0.02 m/s², 1e-3 rad/s ≈ 0.06 °/s) are a typical calibrated MEMS unit's.
    """

    acc_noise_density: float = 2.0e-3
    gyro_noise_density: float = 1.6968e-4
    acc_bias_random_walk: float = 3.0e-3
    gyro_bias_random_walk: float = 1.9393e-5
    acc_bias_init_std: float = 0.02
    gyro_bias_init_std: float = 1.0e-3

    @classmethod
    def noiseless(cls) -> ImuNoise:
        """A perfect IMU: all densities and initial biases zero."""
        return cls(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)

    def validate(self) -> None:
        """Raise ``ConfigError`` naming the first negative or non-finite field."""
        for key, value in vars(self).items():
            if not (np.isfinite(value) and value >= 0):
                raise ConfigError(f"ImuNoise.{key} must be a finite number >= 0, got {value!r}")


@dataclass(eq=False)
class ImuData:
    """IMU samples: ``times`` (K,) s; ``acc`` (K, 3) measured specific force in the sensor frame,
    m/s²; ``gyro`` (K, 3) measured turn rate in the sensor frame, rad/s; ``acc_bias`` and
    ``gyro_bias`` (K, 3) the true biases contained in them; ``acc_true`` and ``gyro_true`` (K, 3)
    the noise- and bias-free values (``None`` when read from a file)."""

    times: FloatArray
    acc: FloatArray
    gyro: FloatArray
    acc_bias: FloatArray
    gyro_bias: FloatArray
    acc_true: FloatArray | None = None
    gyro_true: FloatArray | None = None

    def __len__(self) -> int:
        return len(self.times)

    @property
    def rate_hz(self) -> float:
        """Sample rate from the mean time step (Hz); 0 for fewer than two samples."""
        if len(self.times) < 2:
            return 0.0
        return float((len(self.times) - 1) / (self.times[-1] - self.times[0]))


def _noise_and_bias(
    rng: np.random.Generator,
    n: int,
    rate_hz: float,
    density: float,
    walk: float,
    init_std: float,
) -> tuple[FloatArray, FloatArray]:
    """White noise (n, 3) and a random-walk bias (n, 3) for one sensor triad."""
    white = rng.standard_normal((n, 3)) * (density * np.sqrt(rate_hz))
    steps = rng.standard_normal((n, 3)) * (walk / np.sqrt(rate_hz))
    steps[0] = rng.standard_normal(3) * init_std
    return white, np.cumsum(steps, axis=0)


def simulate_imu(
    drive: Motion,
    rate_hz: float = 200.0,
    noise: ImuNoise | None = None,
    rng: np.random.Generator | None = None,
    gravity: float = 9.81,
) -> ImuData:
    """Sample an IMU at the drive's sensor over ``[drive.times[0], drive.times[-1]]`` at
    ``rate_hz``.

    ``noise`` defaults to ``ImuNoise()`` (ADIS16448-like); ``rng`` supplies every random draw
    (``None`` means ``np.random.default_rng(0)``, so an unseeded call is still reproducible);
    ``gravity`` in m/s². Returns measurements with their true biases and the error-free values.
    """
    noise = ImuNoise() if noise is None else noise
    noise.validate()
    if not (np.isfinite(rate_hz) and rate_hz > 0):
        raise ConfigError(f"rate_hz must be a positive number, got {rate_hz!r}")
    rng = np.random.default_rng(0) if rng is None else rng
    t0, t1 = float(drive.times[0]), float(drive.times[-1])
    n = int(np.floor((t1 - t0) * rate_hz + 1e-9)) + 1
    times = t0 + np.arange(n) / rate_hz

    rot = drive.pose_at(times)[:, :3, :3]
    g = np.array([0.0, 0.0, -gravity])
    acc_world = drive.acceleration_at(times) - g
    # Rᵀ x for each sample: world vectors into the sensor frame
    acc_true = np.einsum("kji,kj->ki", rot, acc_world)
    gyro_true = np.einsum("kji,kj->ki", rot, drive.angular_velocity_at(times))

    acc_white, acc_bias = _noise_and_bias(
        rng,
        n,
        rate_hz,
        noise.acc_noise_density,
        noise.acc_bias_random_walk,
        noise.acc_bias_init_std,
    )
    gyro_white, gyro_bias = _noise_and_bias(
        rng,
        n,
        rate_hz,
        noise.gyro_noise_density,
        noise.gyro_bias_random_walk,
        noise.gyro_bias_init_std,
    )
    return ImuData(
        times=times,
        acc=acc_true + acc_bias + acc_white,
        gyro=gyro_true + gyro_bias + gyro_white,
        acc_bias=acc_bias,
        gyro_bias=gyro_bias,
        acc_true=acc_true,
        gyro_true=gyro_true,
    )


def write_imu_csv(path: str | Path, imu: ImuData) -> None:
    """Write the IMU samples as CSV (header ``IMU_CSV_COLUMNS``: time, measured acc and gyro, true
    biases; SI units), atomically."""
    rows = np.column_stack([imu.times, imu.acc, imu.gyro, imu.acc_bias, imu.gyro_bias])
    with atomic_open(path) as handle:
        handle.write(",".join(IMU_CSV_COLUMNS) + "\n")
        np.savetxt(handle, rows, fmt="%.9g", delimiter=",")


def read_imu_csv(path: str | Path) -> ImuData:
    """Read a file written by ``write_imu_csv``; a malformed line raises ``InputFormatError``
    naming file and line (the error-free values are not stored, so they are ``None``)."""
    path = Path(path)
    if not path.is_file():
        raise InputFormatError(path, None, "file not found")
    width = len(IMU_CSV_COLUMNS)
    rows: list[list[float]] = []
    with open(path) as handle:
        for lineno, line in enumerate(handle, start=1):
            text = line.strip()
            if not text or text.startswith("#") or (lineno == 1 and text.startswith("t_s")):
                continue
            try:
                values = [float(v) for v in text.split(",")]
            except ValueError as exc:
                raise InputFormatError(path, lineno, f"non-numeric value ({exc})") from None
            if len(values) != width:
                raise InputFormatError(path, lineno, f"{len(values)} columns, expected {width}")
            rows.append(values)
    data = np.asarray(rows, dtype=np.float64).reshape(-1, width)
    return ImuData(
        times=data[:, 0],
        acc=data[:, 1:4],
        gyro=data[:, 4:7],
        acc_bias=data[:, 7:10],
        gyro_bias=data[:, 10:13],
    )
