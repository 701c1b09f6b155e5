"""The race-car simulator (speed profile, drive, continuous-time motion) and the IMU simulator."""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from adaptive_slam.errors import ConfigError, InputFormatError
from adaptive_slam.sim.imu import ImuData, ImuNoise, read_imu_csv, simulate_imu, write_imu_csv
from adaptive_slam.sim.vehicle import (
    Drive,
    DriveConfig,
    LoopPath,
    select_line,
    simulate_drive,
    speed_profile,
)

FloatArray = NDArray[np.float64]
HeightFn = Callable[[FloatArray], FloatArray]

STRAIGHT_M = 400.0
TURN_R_M = 60.0


def circle(radius: float, n: int = 200) -> FloatArray:
    th = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    return radius * np.column_stack([np.cos(th), np.sin(th)])


def stadium(straight: float = STRAIGHT_M, radius: float = TURN_R_M, ds: float = 1.0) -> FloatArray:
    """Counter-clockwise stadium: bottom straight (y = −R) from x = 0 to L, right semicircle, top
    straight back, left semicircle; points about ``ds`` apart."""
    n = int(straight / ds)
    m = int(np.pi * radius / ds)
    xs = np.linspace(0.0, straight, n, endpoint=False)
    a1 = np.linspace(-np.pi / 2, np.pi / 2, m, endpoint=False)
    a2 = np.linspace(np.pi / 2, 3 * np.pi / 2, m, endpoint=False)
    return np.vstack(
        [
            np.column_stack([xs, np.full(n, -radius)]),
            np.column_stack([straight + radius * np.cos(a1), radius * np.sin(a1)]),
            np.column_stack([straight - xs, np.full(n, radius)]),
            np.column_stack([radius * np.cos(a2), radius * np.sin(a2)]),
        ]
    )


def closed_arc_length(xy: FloatArray) -> FloatArray:
    """Arc length (N+1,) at each point and at the closing repeat of the first."""
    closed = np.vstack([xy, xy[:1]])
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(closed, axis=0), axis=1))])


def hills(p: FloatArray) -> FloatArray:
    """A smooth height field (metres) with slopes of a few percent."""
    return 3.0 * np.sin(p[:, 0] / 150.0) + 2.0 * np.cos(p[:, 1] / 90.0)


# --------------------------------------------------------------------------------------------------
# path and speed profile


def test_loop_path_circle_length_curvature_and_arc_length_parameter() -> None:
    path = LoopPath(circle(100.0), smoothing_m=0.0)
    assert path.length_m == pytest.approx(2 * np.pi * 100.0, rel=1e-6)
    s = np.linspace(0.0, path.length_m, 500)
    assert np.abs(path.curvature(s) - 0.01).max() < 1e-5
    # the spline parameter is arc length: unit tangent everywhere
    assert np.abs(np.linalg.norm(path.derivative(s), axis=1) - 1.0).max() < 1e-6
    # counter-clockwise circle starting at (100, 0): heading +90° there
    assert path.heading(0.0) == pytest.approx(np.pi / 2, abs=1e-6)
    # a repeated closing point is dropped, not treated as a zero-length step
    closed = np.vstack([circle(100.0), circle(100.0)[:1]])
    assert LoopPath(closed).length_m == pytest.approx(LoopPath(circle(100.0)).length_m, rel=1e-9)


def test_speed_profile_circle_is_grip_limited_everywhere() -> None:
    # v = sqrt(a_lat · R) = sqrt(20 · 100) ≈ 44.72 m/s, below v_max 54
    expected = math.sqrt(2000.0)
    v = speed_profile(circle(100.0), 54.0, 20.0, 8.0, 15.0, smoothing_m=0.0)
    assert v.shape == (200,)
    assert np.abs(v - expected).max() < 1e-3 * expected
    # default 5 m smoothing shrinks the circle by ~0.1 %: v within 0.1 %
    v_smooth = speed_profile(circle(100.0), 54.0, 20.0, 8.0, 15.0)
    assert np.abs(v_smooth - expected).max() < 1e-3 * expected


def test_speed_profile_floor_and_ceiling() -> None:
    # a 10 m hairpin circle: grip allows sqrt(200) ≈ 14.1 m/s, the floor v_min = 20 wins
    v = speed_profile(circle(10.0), 54.0, 20.0, 8.0, 15.0, v_min_mps=20.0, smoothing_m=0.0)
    assert np.allclose(v, 20.0)
    # a huge circle: grip allows 141 m/s, v_max = 54 caps it
    v = speed_profile(circle(1000.0, 2000), 54.0, 20.0, 8.0, 15.0)
    assert np.allclose(v, 54.0)


def test_speed_profile_stadium_brakes_before_and_accelerates_after_the_turn() -> None:
    xy = stadium()
    a_accel, a_brake, v_max = 8.0, 15.0, 54.0
    v = speed_profile(xy, v_max, 20.0, a_accel, a_brake, v_min_mps=20.0, smoothing_m=0.0)
    s = closed_arc_length(xy)
    accel = np.diff(np.concatenate([v, v[:1]]) ** 2) / (2.0 * np.diff(s))
    # longitudinal limits hold everywhere (1 % for the resampling between the 0.5 m grid and points)
    assert accel.max() <= a_accel * 1.01
    assert accel.min() >= -a_brake * 1.01
    # and they are used: full braking before the turn, full throttle after it
    assert accel.min() < -0.98 * a_brake
    assert accel.max() > 0.98 * a_accel
    assert v.min() >= 20.0 - 1e-9 and v.max() <= v_max + 1e-9
    v_turn = math.sqrt(20.0 * TURN_R_M)  # 34.64 m/s
    n = int(STRAIGHT_M)
    m = int(np.pi * TURN_R_M)
    apex = n + m // 2
    assert v[apex] == pytest.approx(v_turn, rel=5e-3)
    # braking 54 → 34.6 at 15 m/s² takes (54² − 34.6²) / 30 = 57 m: flat out until 70 m before the
    # turn, braking over the last 50 m
    assert v[n - 70] == pytest.approx(v_max)
    assert np.all(np.diff(v[n - 50 : n]) < 0)
    # accelerating 34.6 → 54 at 8 m/s² takes 107 m after the turn: still accelerating 60 m after
    # the exit, flat out 130 m after it
    exit_index = n + m
    assert np.all(np.diff(v[exit_index + 5 : exit_index + 60]) > 0)
    assert v[exit_index + 130] == pytest.approx(v_max)


def test_speed_profile_rejects_bad_limits() -> None:
    with pytest.raises(ConfigError, match="a_lat_mps2"):
        speed_profile(circle(100.0), 54.0, 0.0, 8.0, 15.0)
    with pytest.raises(ConfigError, match="v_min_mps"):
        speed_profile(circle(100.0), 54.0, 20.0, 8.0, 15.0, v_min_mps=60.0)


# --------------------------------------------------------------------------------------------------
# drive


def test_same_seed_same_drive_and_laps_differ_by_seed() -> None:
    cfg = DriveConfig(laps=3)
    a = simulate_drive(stadium(), cfg, np.random.default_rng(7))
    b = simulate_drive(stadium(), cfg, np.random.default_rng(7))
    c = simulate_drive(stadium(), cfg, np.random.default_rng(8))
    np.testing.assert_array_equal(a.poses, b.poses)
    np.testing.assert_array_equal(a.times, b.times)
    assert not np.allclose(a.lap_scales, c.lap_scales)
    assert np.all(np.abs(a.lap_scales - 1.0) <= 0.1)
    assert len(set(np.round(a.lap_scales, 6))) == 3


def test_drive_standstill_launch_bounds_and_poses() -> None:
    cfg = DriveConfig(laps=2, start_standstill_s=5.0, speed_scale_jitter=0.1)
    drive = simulate_drive(stadium(), cfg, np.random.default_rng(3))
    dt = 1.0 / cfg.rate_hz
    assert np.allclose(np.diff(drive.times), dt)
    still = drive.times <= 5.0
    assert still.sum() == 51
    assert np.all(drive.speed[still] == 0.0)
    assert np.abs(drive.poses[still] - drive.poses[0]).max() == 0.0
    # launch from rest at a_accel: 1 s after the standstill the car does 8 m/s and has gone 4 m
    assert drive.speed[60] == pytest.approx(8.0, rel=1e-6)
    assert drive.s[60] == pytest.approx(4.0, rel=1e-6)
    # s is monotone and unwrapped; both laps are driven
    assert np.all(np.diff(drive.s) >= 0)
    assert drive.s[-1] == pytest.approx(2 * drive.lap_length_m, abs=54.0 * dt)
    assert set(drive.lap.tolist()) == {0, 1}
    # after the launch (54 m/s needs 6.75 s at 8 m/s²) speeds stay inside [v_min, v_max]
    moving = drive.times > 5.0 + cfg.v_max_mps / cfg.a_accel_mps2
    assert drive.speed[moving].min() >= cfg.v_min_mps - 1e-9
    assert drive.speed.max() <= cfg.v_max_mps + 1e-6
    # the first sample lies at the start, at sensor height, looking along +x (the start is where
    # the turn meets the straight: the 5 m smoothing moves the line there by 0.1 m)
    assert drive.poses[0, :3, 3] == pytest.approx([0.0, -TURN_R_M, 0.9], abs=0.15)
    assert drive.poses[0, :3, 0] == pytest.approx([1.0, 0.0, 0.0], abs=0.05)
    # x forward: the sensor's x axis is the direction of motion
    moving_idx = np.flatnonzero(drive.speed > 1.0)
    v = drive.velocity_at(drive.times[moving_idx])
    heading = v / np.linalg.norm(v, axis=1, keepdims=True)
    assert np.abs(np.einsum("ki,ki->k", heading, drive.poses[moving_idx, :3, 0]) - 1).max() < 1e-9


def test_flying_start_begins_at_lap_speed() -> None:
    cfg = DriveConfig(speed_scale_jitter=0.0)
    drive = simulate_drive(stadium(), cfg, np.random.default_rng(0))
    # the start is the exit of the left turn: the steady lap's speed there, 37 m/s
    v = speed_profile(stadium(), cfg.v_max_mps, cfg.a_lat_mps2, cfg.a_accel_mps2, cfg.a_brake_mps2)
    assert drive.speed[0] == pytest.approx(v[0], rel=1e-3)
    assert 35.0 < drive.speed[0] < 40.0
    assert drive.duration_s == pytest.approx(drive.times[-1], abs=0.1)


def test_pose_at_matches_samples_and_takes_a_sweep() -> None:
    drive = simulate_drive(stadium(), DriveConfig(laps=2), np.random.default_rng(1), hills)
    np.testing.assert_allclose(drive.pose_at(drive.times), drive.poses, atol=1e-12)
    assert drive.pose_at(float(drive.times[10])).shape == (4, 4)
    sweep = 20.0 + np.linspace(0.0, 0.1, 1024)
    poses = drive.pose_at(sweep)
    assert poses.shape == (1024, 4, 4) and np.isfinite(poses).all()


@pytest.mark.parametrize("height_fn", [None, hills], ids=["flat", "hills"])
def test_motion_derivatives_are_consistent(height_fn: HeightFn | None) -> None:
    drive = simulate_drive(
        stadium(), DriveConfig(laps=1, start_standstill_s=1.0), np.random.default_rng(2), height_fn
    )
    t = np.linspace(1.5, drive.duration_s - 0.5, 1500)
    e = 1e-4
    pos = lambda tt: drive.pose_at(tt)[:, :3, 3]  # noqa: E731
    vel_fd = (pos(t + e) - pos(t - e)) / (2 * e)
    assert np.abs(vel_fd - drive.velocity_at(t)).max() < 1e-4
    acc_fd = (drive.velocity_at(t + e) - drive.velocity_at(t - e)) / (2 * e)
    # the along-track acceleration is piecewise constant: a few samples straddle its jumps
    err = np.linalg.norm(acc_fd - drive.acceleration_at(t), axis=1)
    assert np.percentile(err, 99) < 1e-3
    r1, r0 = drive.pose_at(t + e)[:, :3, :3], drive.pose_at(t - e)[:, :3, :3]
    w_fd = Rotation.from_matrix(r1 @ np.swapaxes(r0, 1, 2)).as_rotvec() / (2 * e)
    assert np.abs(w_fd - drive.angular_velocity_at(t)).max() < 1e-4
    # yaw rate v κ in the turns: 34.6 m/s / 60 m ≈ 0.58 rad/s, times the lap's speed scale
    assert np.abs(drive.angular_velocity_at(t)[:, 2]).max() == pytest.approx(
        drive.lap_scales[0] * math.sqrt(20.0 * TURN_R_M) / TURN_R_M, rel=0.02
    )
    if height_fn is not None:
        xy = drive.positions[:, :2]
        assert drive.positions[:, 2] == pytest.approx(hills(xy) + 0.9, abs=1e-9)
        pitch_roll = np.abs(Rotation.from_matrix(drive.poses[:, :3, :3]).as_euler("ZYX")[:, 1:])
        assert 0.005 < pitch_roll.max() < 0.05  # slopes of a few percent


def test_drive_config_errors_name_the_key() -> None:
    with pytest.raises(ConfigError, match="line"):
        DriveConfig(line="inside").validate()
    with pytest.raises(ConfigError, match="laps"):
        DriveConfig(laps=0).validate()
    with pytest.raises(ConfigError, match="speed_scale_jitter"):
        DriveConfig(speed_scale_jitter=1.5).validate()
    with pytest.raises(ConfigError, match="no racing line"):
        select_line(circle(100.0), None, "raceline")
    assert select_line(circle(100.0), circle(90.0), "raceline")[0, 0] == pytest.approx(90.0)


# --------------------------------------------------------------------------------------------------
# IMU


def integrate_imu(imu: ImuData, pose0: FloatArray, vel0: FloatArray, gravity: float) -> FloatArray:
    """Strapdown integration (trapezoid in rotation rate and acceleration) → positions (K, 3)."""
    rot = pose0[:3, :3].copy()
    p = pose0[:3, 3].copy()
    v = np.asarray(vel0, dtype=float).copy()
    g = np.array([0.0, 0.0, -gravity])
    out = [p.copy()]
    for k in range(len(imu.times) - 1):
        dt = imu.times[k + 1] - imu.times[k]
        rot1 = rot @ Rotation.from_rotvec(0.5 * (imu.gyro[k] + imu.gyro[k + 1]) * dt).as_matrix()
        a0 = rot @ imu.acc[k] + g
        a1 = rot1 @ imu.acc[k + 1] + g
        p = p + v * dt + dt * dt * (a0 / 3.0 + a1 / 6.0)
        v = v + 0.5 * (a0 + a1) * dt
        rot = rot1
        out.append(p.copy())
    return np.asarray(out)


def window(imu: ImuData, t0: float, t1: float) -> ImuData:
    m = (imu.times >= t0) & (imu.times <= t1)
    return ImuData(imu.times[m], imu.acc[m], imu.gyro[m], imu.acc_bias[m], imu.gyro_bias[m])


@pytest.mark.parametrize("height_fn", [None, hills], ids=["flat", "hills"])
def test_noise_free_imu_integrates_to_the_drive(height_fn: HeightFn | None) -> None:
    drive = simulate_drive(
        stadium(), DriveConfig(start_standstill_s=2.0), np.random.default_rng(1), height_fn
    )
    imu = simulate_imu(drive, 200.0, ImuNoise.noiseless(), np.random.default_rng(0))
    assert imu.rate_hz == pytest.approx(200.0)
    # 10 s from rest through the launch (≈ 250 m): within 0.25 m — the error is the trapezoid
    # rule meeting the step from 0 to 8 m/s² at the launch
    part = window(imu, 0.0, 10.0)
    est = integrate_imu(part, drive.pose_at(part.times[0]), drive.velocity_at(part.times[0]), 9.81)
    err = np.linalg.norm(est - drive.pose_at(part.times)[:, :3, 3], axis=1).max()
    assert err < 0.25, err
    # 10 s at racing speed through a braking zone and a turn (≈ 400 m): within 0.1 m
    part = window(imu, 3.0, 13.0)
    est = integrate_imu(part, drive.pose_at(part.times[0]), drive.velocity_at(part.times[0]), 9.81)
    err = np.linalg.norm(est - drive.pose_at(part.times)[:, :3, 3], axis=1).max()
    assert err < 0.1, err
    assert drive.s_at(13.0) - drive.s_at(3.0) > 350.0


def test_standing_car_measures_gravity_only() -> None:
    drive = simulate_drive(stadium(), DriveConfig(start_standstill_s=3.0), np.random.default_rng(1))
    imu = simulate_imu(drive, 200.0, ImuNoise.noiseless(), np.random.default_rng(0), gravity=9.81)
    still = imu.times < 3.0
    assert np.abs(imu.acc[still] - [0.0, 0.0, 9.81]).max() < 1e-12
    assert np.abs(imu.gyro[still]).max() < 1e-12
    # with noise: the mean over the 3 s standstill is gravity plus the bias (600 samples of
    # 0.028 m/s² white noise: 1.2e-3 m/s² standard error)
    noisy = simulate_imu(drive, 200.0, ImuNoise(), np.random.default_rng(5))
    mean = (noisy.acc - noisy.acc_bias)[still].mean(axis=0)
    assert mean == pytest.approx([0.0, 0.0, 9.81], abs=5e-3)


def test_imu_noise_matches_the_densities() -> None:
    drive = simulate_drive(stadium(), DriveConfig(speed_scale_jitter=0.0), np.random.default_rng(1))
    rate = 200.0
    noise = ImuNoise()
    imu = simulate_imu(drive, rate, noise, np.random.default_rng(11))
    assert imu.acc_true is not None and imu.gyro_true is not None
    acc_white = imu.acc - imu.acc_true - imu.acc_bias
    gyro_white = imu.gyro - imu.gyro_true - imu.gyro_bias
    assert acc_white.std() == pytest.approx(noise.acc_noise_density * math.sqrt(rate), rel=0.1)
    assert gyro_white.std() == pytest.approx(noise.gyro_noise_density * math.sqrt(rate), rel=0.1)
    # bias random walk: increments of std σ_b √Δt
    step = 1.0 / math.sqrt(rate)
    assert np.diff(imu.acc_bias, axis=0).std() == pytest.approx(
        noise.acc_bias_random_walk * step, rel=0.1
    )
    assert np.diff(imu.gyro_bias, axis=0).std() == pytest.approx(
        noise.gyro_bias_random_walk * step, rel=0.1
    )
    assert len(imu) > 4000  # > 20 s × 200 Hz × 3 axes: std estimates good to ~1 %


def test_imu_same_seed_same_output_and_csv_round_trip(tmp_path: Path) -> None:
    drive = simulate_drive(stadium(), DriveConfig(), np.random.default_rng(1))
    a = simulate_imu(drive, 100.0, ImuNoise(), np.random.default_rng(4))
    b = simulate_imu(drive, 100.0, ImuNoise(), np.random.default_rng(4))
    c = simulate_imu(drive, 100.0, ImuNoise(), np.random.default_rng(5))
    np.testing.assert_array_equal(a.acc, b.acc)
    np.testing.assert_array_equal(a.gyro, b.gyro)
    assert not np.allclose(a.acc, c.acc)
    path = tmp_path / "imu.csv"
    write_imu_csv(path, a)
    back = read_imu_csv(path)
    np.testing.assert_allclose(back.times, a.times, atol=1e-6)
    np.testing.assert_allclose(back.acc, a.acc, rtol=1e-8, atol=1e-9)
    np.testing.assert_allclose(back.gyro_bias, a.gyro_bias, rtol=1e-8, atol=1e-12)
    lines = path.read_text().splitlines()
    lines[3] = "0.1,abc" + lines[3][3:]
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(InputFormatError, match=r"imu\.csv:4"):
        read_imu_csv(path)


def test_imu_rejects_bad_noise() -> None:
    drive: Drive = simulate_drive(stadium(), DriveConfig(), np.random.default_rng(1))
    with pytest.raises(ConfigError, match="acc_noise_density"):
        simulate_imu(drive, 200.0, ImuNoise(acc_noise_density=-1.0))
