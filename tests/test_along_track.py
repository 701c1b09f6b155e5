"""The along-track checks (``lidar.along_track``) on constructed motions with exact values, and
the wheel-speed sensor's error model (``sim.wheel_speed``)."""

from __future__ import annotations

import numpy as np
import pytest

from adaptive_slam.errors import ConfigError
from adaptive_slam.lidar.along_track import AlongTrackCheck
from adaptive_slam.sim.wheel_speed import WheelSpeedNoise, simulate_wheel_speed

G = 9.81
PERIOD = 0.1
IMU_T = np.arange(0.0, 5.0 + 1e-9, 0.01)


def pose(x: float, pitch: float = 0.0) -> np.ndarray:
    """Sensor pose at ``x`` along a straight road climbing at ``pitch`` (x forward, z up)."""
    out = np.eye(4)
    c, s = np.cos(pitch), np.sin(pitch)
    out[:3, :3] = [[c, 0.0, -s], [0.0, 1.0, 0.0], [s, 0.0, c]]  # body x = (c, 0, s)
    out[:3, 3] = [x * c, 0.0, x * s]
    return out


def feed(check: AlongTrackCheck, xs: np.ndarray, pitch: float = 0.0) -> None:
    for k, x in enumerate(xs):
        check.update(k * PERIOD, pose(float(x), pitch))


def test_nan_until_two_windows_then_zero_for_a_true_estimate() -> None:
    a, v0 = 2.0, 20.0
    check = AlongTrackCheck(5, IMU_T, np.full(len(IMU_T), a))
    times = np.arange(11) * PERIOD
    xs = v0 * times + 0.5 * a * times**2
    feed(check, xs[:10])
    assert np.isnan(check.imu_gap())  # 10 positions < 2·5 + 1
    check.update(times[10], pose(float(xs[10])))
    assert check.estimated_speed_change() == pytest.approx(a * 0.5)
    assert check.imu_speed_change() == pytest.approx(a * 0.5)
    assert check.imu_gap() == pytest.approx(0.0, abs=1e-9)
    check.reset()
    assert np.isnan(check.imu_gap())


def test_constant_velocity_estimate_of_a_braking_car() -> None:
    # the estimate keeps 30 m/s while the accelerometer reads −6 m/s² (braking): the mean speed
    # over the last 0.5 s should have dropped by 3 m/s
    check = AlongTrackCheck(5, IMU_T, np.full(len(IMU_T), -6.0))
    feed(check, 30.0 * np.arange(11) * PERIOD)
    assert check.imu_gap() == pytest.approx(3.0)


def test_drift_at_constant_speed_against_a_still_accelerometer() -> None:
    # the estimate's speed steps from 20 to 22 m/s half-way; the car holds 20 m/s
    check = AlongTrackCheck(5, IMU_T, np.zeros(len(IMU_T)))
    steps = np.r_[np.full(5, 2.0), np.full(5, 2.2)]
    feed(check, np.r_[0.0, np.cumsum(steps)])
    assert check.imu_gap() == pytest.approx(2.0)


def test_gravity_along_a_slope_is_not_acceleration() -> None:
    pitch = np.deg2rad(5.0)
    f_x = np.full(len(IMU_T), G * np.sin(pitch))  # constant speed uphill: f = Rᵀ(0 − g)
    check = AlongTrackCheck(5, IMU_T, f_x)
    feed(check, 25.0 * np.arange(11) * PERIOD, pitch)
    assert check.imu_gap() == pytest.approx(0.0, abs=1e-9)


def test_the_second_window_weights_a_sample_by_its_distance_from_the_window_edge() -> None:
    # one 0.01 s pulse of 100 m/s² at the end of the older window (just before t1 = 0.5 s):
    # it raises every later speed by 1 m/s, the older window's mean by (0.5 − 0.495)/0.5 of it
    acc = np.where(np.isclose(IMU_T, 0.5), 100.0, 0.0)
    check = AlongTrackCheck(5, IMU_T, acc)
    feed(check, 10.0 * np.arange(11) * PERIOD)
    assert check.imu_speed_change() == pytest.approx(1.0 - 0.01)


def test_a_lagged_window_pair_integrates_the_whole_gap() -> None:
    # windows of 2 scans whose ends are 6 scans apart: the estimate holds 20 m/s while the car
    # accelerates at 1 m/s² all along — the mean speeds differ by a · 0.6 s
    check = AlongTrackCheck(2, lag_scans=6, imu_times=IMU_T, imu_acc_x=np.ones(len(IMU_T)))
    feed(check, 20.0 * np.arange(8) * PERIOD)
    assert np.isnan(check.imu_gap())  # 8 positions < 6 + 2 + 1
    check.update(0.8, pose(16.0))
    assert check.imu_speed_change() == pytest.approx(0.6)
    assert check.imu_gap() == pytest.approx(0.6)


def test_wheel_gap_is_the_speed_error() -> None:
    wheel_t = np.arange(0.0, 3.0, 0.01)
    check = AlongTrackCheck(5, wheel_times=wheel_t, wheel_speed=np.full(len(wheel_t), 20.0))
    feed(check, 21.0 * np.arange(6) * PERIOD)
    assert check.wheel_gap() == pytest.approx(1.0)
    assert np.isnan(check.imu_gap())  # no IMU given


def test_bad_settings_are_refused() -> None:
    with pytest.raises(ConfigError, match="window_scans"):
        AlongTrackCheck(0)
    with pytest.raises(ConfigError, match="lag_scans"):
        AlongTrackCheck(5, lag_scans=-1)
    with pytest.raises(ConfigError, match="imu_times"):
        AlongTrackCheck(5, IMU_T, None)
    with pytest.raises(ConfigError, match="WheelSpeedNoise.slip_stiffness"):
        WheelSpeedNoise(slip_stiffness=-1.0).validate()
    check = AlongTrackCheck(5)
    check.update(1.0, np.eye(4))
    with pytest.raises(ConfigError, match="increase"):
        check.update(1.0, np.eye(4))


class _Drive:
    """A straight drive at 20 m/s, braking at 6 m/s² from t = 1 s (what the sensor reads)."""

    times = np.arange(0.0, 2.0 + 1e-9, 0.1)

    def velocity_at(self, t: np.ndarray) -> np.ndarray:
        v = np.where(t < 1.0, 20.0, 20.0 - 6.0 * (t - 1.0))
        return np.stack([v, np.zeros_like(v), np.zeros_like(v)], axis=1)

    def acceleration_at(self, t: np.ndarray) -> np.ndarray:
        a = np.where(t < 1.0, 0.0, -6.0)
        return np.stack([a, np.zeros_like(a), np.zeros_like(a)], axis=1)


def test_wheel_speed_model_slips_when_braking() -> None:
    drive = _Drive()
    clean = simulate_wheel_speed(drive, noise=WheelSpeedNoise.noiseless())  # type: ignore[arg-type]
    assert clean.scale == 1.0
    assert clean.speed[:100] == pytest.approx(20.0)
    noise = WheelSpeedNoise(scale_std=0.0, slip_stiffness=15.0, noise_std=0.0)
    slip = simulate_wheel_speed(drive, noise=noise)  # type: ignore[arg-type]
    v = 20.0 - 6.0 * (slip.times[150] - 1.0)
    assert slip.speed[150] == pytest.approx(v * (1.0 - 6.0 / (G * 15.0)))
    assert slip.speed[50] == pytest.approx(20.0)
