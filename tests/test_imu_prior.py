"""The IMU motion prior of the 3D front-end: propagation reproduces the drive's motion from
noiseless samples, the localizer holds a lap with it, and it is refused without an IMU."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from adaptive_slam.apps.race_laps import run_laps
from adaptive_slam.errors import ConfigError
from adaptive_slam.geometry import se3
from adaptive_slam.lidar.localizer import AdaptiveLocalizer, FrontEndConfig, ImuStream
from adaptive_slam.lidar.race_scenario import RaceScenario
from adaptive_slam.sim.imu import ImuNoise, simulate_imu
from tests.test_localizer import scenario  # noqa: F401  (the walled stadium fixture)


def test_propagation_follows_the_drive(scenario: RaceScenario) -> None:  # noqa: F811
    drive = scenario.drive(1, 0)
    data = simulate_imu(drive, rate_hz=200.0, noise=ImuNoise.noiseless())
    imu = ImuStream.from_data(data)
    worst = 0.0
    for i in range(5, len(drive.times) - 1, 17):
        t0, t1 = float(drive.times[i]), float(drive.times[i + 1])
        p0, p1 = drive.pose_at(np.array([t0, t1]))
        eps = 1e-4
        pa, pb = drive.pose_at(np.array([t0 - eps, t0 + eps]))
        v0 = (pb[:3, 3] - pa[:3, 3]) / (2 * eps)
        pred, v1 = imu.propagate(p0, v0, t0, t1)
        worst = max(worst, se3.translation_error(pred, p1))
        assert se3.rotation_error_rad(pred, p1) < 2e-3
    # zero-order hold at 200 Hz over one 0.1 s scan period: millimetres
    assert worst < 0.02


def test_stream_is_validated() -> None:
    t = np.array([0.0, 0.01, 0.02])
    z = np.zeros((3, 3))
    with pytest.raises(ConfigError, match="increase strictly"):
        ImuStream(np.array([0.0, 0.02, 0.01]), z, z)
    with pytest.raises(ConfigError, match="matching"):
        ImuStream(t, z[:2], z)
    # at rest the accelerometer reads +g along z: nothing moves
    rest = ImuStream(t, np.tile([0.0, 0.0, 9.81], (3, 1)), z)
    pose, v = rest.propagate(np.eye(4), np.zeros(3), 0.0, 0.02)
    assert np.allclose(pose, np.eye(4)) and np.allclose(v, 0.0)


def test_motion_prior_needs_an_imu_and_a_known_name(scenario: RaceScenario) -> None:  # noqa: F811
    with pytest.raises(ConfigError, match="motion_prior must be one of"):
        FrontEndConfig(motion_prior="kalman")
    with pytest.raises(ConfigError, match="needs an IMU stream"):
        AdaptiveLocalizer(scenario.prior_map(), np.eye(4), FrontEndConfig(motion_prior="imu"))


def test_imu_prior_holds_the_walled_lap(scenario: RaceScenario) -> None:  # noqa: F811
    fe = dataclasses.replace(FrontEndConfig(), motion_prior="imu")
    rows, records, drive, _ = run_laps(scenario, fe, laps=1, seed=0, max_scans=120)
    err = np.array([r["position_error_m"] for r in rows])
    assert len(rows) == 120 and not records[0].failed
    assert float(np.sqrt(np.mean(err**2))) < 0.3
