"""Issue 16 B: simulated urban drives (simulate-drive), the pose spline's IMU, and the LIO reader
(simulated / KITTI-style folders and KITTI raw drives) with its errors. Tiny fixtures only."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from adaptive_slam.cli import main
from adaptive_slam.datasets.kitti import lidar_to_camera_poses, read_kitti_bin, write_kitti_folder
from adaptive_slam.datasets.lio_sequence import (
    azimuth_columns,
    elevation_rings,
    read_lio_sequence,
    sweep_fraction,
)
from adaptive_slam.datasets.pointcloud import PointCloudScan
from adaptive_slam.errors import InputFormatError
from adaptive_slam.sim.imu import ImuNoise, simulate_imu, write_imu_csv
from adaptive_slam.sim.lidar3d import LidarModel, cast_scan
from adaptive_slam.sim.pose_spline import PoseSpline
from adaptive_slam.sim.urban import UrbanConfig, UrbanWorld
from adaptive_slam.sim.urban_drive import KITTI_TR_00_02, plan_drive, simulate_urban_drive

SMALL_LIDAR = LidarModel(n_rings=8, n_columns=128, max_range_m=60.0)
SMALL_WORLD = UrbanConfig(ground_margin_m=30.0, ground_resolution_m=3.0)


def _lidar_poses(n: int = 60, rate_hz: float = 9.6) -> tuple[np.ndarray, np.ndarray]:
    """A gentle S-curve at 8 m/s with a little pitch, sampled at KITTI's ~9.6 Hz, with 1 cm
    jitter as in the recorded ground truth."""
    t = np.arange(n) / rate_hz
    rng = np.random.default_rng(7)
    x = 8.0 * t
    y = 3.0 * np.sin(0.3 * t)
    z = 0.2 * np.sin(0.2 * t)
    yaw = np.arctan2(0.9 * np.cos(0.3 * t), 8.0)
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, :3, :3] = Rotation.from_euler(
        "ZYX", np.column_stack([yaw, 0.01 * t, 0 * t])
    ).as_matrix()
    poses[:, :3, 3] = np.column_stack([x, y, z]) + 0.01 * rng.standard_normal((n, 3))
    return t, poses


def _write_kitti_poses(path: Path) -> Path:
    """The S-curve as a 13-column KITTI file (time + camera-0 pose), as in kitti-poses/."""
    t, lidar = _lidar_poses()
    lidar = np.linalg.inv(lidar[0]) @ lidar
    cam = lidar_to_camera_poses(lidar, KITTI_TR_00_02)
    np.savetxt(path, np.column_stack([t, cam[:, :3, :].reshape(len(t), 12)]), fmt="%.9e")
    return path


def _simulate(tmp_path: Path, name: str, seed: int = 3, frames: int = 3) -> Path:
    out = tmp_path / name
    simulate_urban_drive(
        _write_kitti_poses(tmp_path / "poses.txt"),
        out,
        frames=frames,
        seed=seed,
        lidar=SMALL_LIDAR,
        urban=SMALL_WORLD,
    )
    return out


def test_same_seed_same_first_scan_other_seed_differs(tmp_path: Path) -> None:
    a = _simulate(tmp_path, "a", seed=3)
    b = _simulate(tmp_path, "b", seed=3, frames=2)
    c = _simulate(tmp_path, "c", seed=4)
    first = (a / "velodyne" / "000000.bin").read_bytes()
    assert len(first) > 16 * 100
    assert first == (b / "velodyne" / "000000.bin").read_bytes()  # independent of --frames
    assert first != (c / "velodyne" / "000000.bin").read_bytes()
    assert (a / "imu.csv").read_bytes() != (c / "imu.csv").read_bytes()


def test_drive_folder_round_trip(tmp_path: Path) -> None:
    out = _simulate(tmp_path, "drive", frames=4)
    record = json.loads((out / "drive.json").read_text())
    seq = read_lio_sequence(out)
    assert seq.kind == "simulated_drive" and seq.biases_known
    assert len(seq) == 4 and seq.sweep_period_s == pytest.approx(0.1)
    np.testing.assert_allclose(np.diff(seq.stamps), 0.1, atol=1e-9)
    assert seq.lidar == SMALL_LIDAR and record["frames"] == 4
    # ground truth = the spline at the sweep starts, in the LiDAR frame
    plan = plan_drive(tmp_path / "poses.txt", frames=4, lidar=SMALL_LIDAR)
    assert seq.groundtruth is not None
    np.testing.assert_allclose(seq.groundtruth, plan.spline.pose_at(seq.stamps), atol=1e-9)
    np.testing.assert_allclose(seq.groundtruth[0], np.eye(4), atol=0.05)
    # IMU: 100 Hz over the sweeps, the car on a level road reads about +g on z, biases logged
    assert seq.imu.rate_hz == pytest.approx(100.0)
    assert seq.imu.times[0] == seq.stamps[0] and seq.imu.times[-1] >= seq.stamps[-1] + 0.099
    assert np.mean(seq.imu.acc[:, 2]) == pytest.approx(9.81, abs=0.3)
    assert np.all(np.abs(seq.imu.acc_bias).max(axis=0) > 0)
    # scans: the points as written, per-point times / columns / rings from azimuth and elevation
    scan = seq.scan(1)
    points, _ = read_kitti_bin(out / "velodyne" / "000001.bin")
    np.testing.assert_array_equal(scan.points, points)
    assert scan.stamp == seq.stamps[1] and scan.index == 1
    assert scan.times is not None and scan.column is not None and scan.ring is not None
    assert 0.0 <= scan.times.min() and scan.times.max() < 0.1
    np.testing.assert_allclose(scan.times, scan.column / (128 * 10.0))
    assert set(np.unique(scan.ring)) <= set(range(8)) and len(np.unique(scan.ring)) > 3
    assert seq.scan(-1).index == 3


def test_reader_times_match_the_simulators_columns() -> None:
    """The one azimuth rule gives back cast_scan's own columns, rings and firing times, on a
    moving, turning sensor (points in the sensor frame at their firing times)."""
    world = UrbanWorld.build(_lidar_poses()[1][:, :3, 3], seed=1, config=SMALL_WORLD)
    spline = PoseSpline.fit(*_lidar_poses())
    model = LidarModel(n_rings=16, n_columns=256)
    scan = cast_scan(world.scene, model, spline.pose_at, np.random.default_rng(0), stamp=1.0)
    pts = scan.points.astype(np.float32)  # as stored in a .bin
    assert len(scan) > 1000
    np.testing.assert_array_equal(azimuth_columns(pts, model.n_columns), scan.column)
    np.testing.assert_array_equal(elevation_rings(pts, model), scan.ring)
    assert scan.times is not None
    np.testing.assert_allclose(
        np.floor(sweep_fraction(pts) * 256) / (256 * model.rate_hz), scan.times, atol=1e-12
    )


def test_imu_from_the_spline_against_its_finite_differences() -> None:
    t, poses = _lidar_poses()
    spline = PoseSpline.fit(t, poses)
    imu = simulate_imu(spline.window(1.0, 4.0), rate_hz=100.0, noise=ImuNoise.noiseless())
    assert imu.acc_true is not None and imu.gyro_true is not None
    np.testing.assert_array_equal(imu.acc, imu.acc_true)
    h = 1e-3
    tq = imu.times
    p = [spline.pose_at(tq + k * h) for k in (-1, 0, 1)]
    acc_world = (p[2][:, :3, 3] - 2 * p[1][:, :3, 3] + p[0][:, :3, 3]) / h**2
    rot = p[1][:, :3, :3]
    expected_acc = np.einsum("kji,kj->ki", rot, acc_world + np.array([0.0, 0.0, 9.81]))
    np.testing.assert_allclose(imu.acc, expected_acc, atol=2e-3)
    # body rate from R(t)ᵀ R(t + h): the rotation vector over 2h
    rel = Rotation.from_matrix(np.swapaxes(p[0][:, :3, :3], 1, 2) @ p[2][:, :3, :3])
    np.testing.assert_allclose(imu.gyro, rel.as_rotvec() / (2 * h), atol=1e-5)
    assert np.abs(imu.gyro[:, 2]).max() > 0.01  # it does turn
    # the spline smooths the 1 cm jitter: accelerations stay physical
    assert np.abs(acc_world).max() < 3.0


def _write_raw_fixture(root: Path) -> Path:
    """A 3-frame KITTI raw drive: IMU facing east and driving east at 10 m/s, the Velodyne
    rotated +90° about z from the IMU and 0.8 m behind it (calib R, T)."""
    date = root / "2011_09_26"
    drive = date / "2011_09_26_drive_0001_sync"
    (drive / "velodyne_points" / "data").mkdir(parents=True)
    (drive / "oxts" / "data").mkdir(parents=True)
    r = Rotation.from_euler("z", 90, degrees=True).as_matrix()
    (date / "calib_imu_to_velo.txt").write_text(
        "calib_time: 25-May-2012 14:05:52\n"
        f"R: {' '.join(f'{v:.9e}' for v in r.ravel())}\nT: -0.8 0.3 -0.8\n"
    )
    stamps = [
        "2011-09-26 13:02:25.964389445",
        "2011-09-26 13:02:26.064389445",
        "2011-09-26 13:02:26.164389445",
    ]
    (drive / "velodyne_points" / "timestamps.txt").write_text("\n".join(stamps) + "\n")
    (drive / "oxts" / "timestamps.txt").write_text("\n".join(stamps) + "\n")
    lat0, lon0 = 49.0, 8.4
    dlon = np.rad2deg(1.0 / (6378137.0 * np.cos(np.deg2rad(lat0))))  # 1 m east
    rng = np.random.default_rng(0)
    for i in range(3):
        pts = np.zeros((5, 4), dtype="<f4")
        pts[:, :3] = rng.uniform(-20, 20, (5, 3))
        pts[0, :3] = (-10.0, 1e-3, 0.0)  # just left of behind: the sweep start
        pts[1, :3] = (10.0, 0.0, 0.0)  # straight ahead: half a sweep
        pts.tofile(drive / "velodyne_points" / "data" / f"{i:010d}.bin")
        row = np.zeros(30)
        row[:6] = (lat0, lon0 + i * dlon, 110.0, 0.0, 0.0, 0.0)
        row[8] = 10.0  # vf
        row[11:14] = (1.0, 0.0, 9.81)  # ax ay az
        row[17:20] = (0.0, 0.0, 0.1)  # wx wy wz
        (drive / "oxts" / "data" / f"{i:010d}.txt").write_text(" ".join(f"{v:.12g}" for v in row))
    return drive


def test_kitti_raw_fixture(tmp_path: Path) -> None:
    drive = _write_raw_fixture(tmp_path)
    seq = read_lio_sequence(drive)
    assert seq.kind == "kitti_raw" and not seq.biases_known and len(seq) == 3
    assert seq.sweep_period_s == pytest.approx(0.1, abs=1e-6)
    np.testing.assert_allclose(seq.stamps, [0.0, 0.1, 0.2], atol=1e-6)
    # OXTS stamps = laser facing forward = half a sweep after the start
    np.testing.assert_allclose(seq.imu.times, seq.stamps + 0.05, atol=1e-6)
    # IMU x (forward) is the Velodyne's +y; z stays up
    np.testing.assert_allclose(seq.imu.acc[0], [0.0, 1.0, 9.81], atol=1e-9)
    np.testing.assert_allclose(seq.imu.gyro[0], [0.0, 0.0, 0.1], atol=1e-9)
    np.testing.assert_allclose(seq.imu.acc_bias, 0.0)
    np.testing.assert_allclose(seq.imu_offset_m, [-0.8, 0.3, -0.8])
    # driving east = along the IMU's x = the Velodyne's +y; the world's x is the first LiDAR
    # heading (south here), so the drive runs along the world's +y
    gt = seq.groundtruth
    assert gt is not None
    np.testing.assert_allclose(gt[0], np.eye(4), atol=1e-9)
    np.testing.assert_allclose(gt[2, :3, 3] - gt[1, :3, 3], [0.0, 1.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(gt[:, :3, :3], np.tile(np.eye(3), (3, 1, 1)), atol=1e-9)
    scan = seq.scan(0)
    assert scan.ring is None and scan.column is None and scan.times is not None
    assert scan.times[0] == pytest.approx(0.0, abs=1e-4) and scan.times[1] == pytest.approx(0.05)


def test_kitti_style_folder_without_record(tmp_path: Path) -> None:
    scans = [
        PointCloudScan(np.array([[5.0, 0.0, 0.0], [0.0, 5.0, 1.0]]), stamp=0.1 * i)
        for i in range(3)
    ]
    folder = write_kitti_folder(tmp_path / "own", scans, np.tile(np.eye(4), (3, 1, 1)))
    t, _ = _lidar_poses()
    spline = PoseSpline.fit(t, _lidar_poses()[1])
    write_imu_csv(folder / "imu.csv", simulate_imu(spline.window(0.0, 0.3), rate_hz=100.0))
    seq = read_lio_sequence(folder)
    assert seq.kind == "kitti_style" and not seq.biases_known and seq.lidar is None
    times = seq.scan(2).times
    assert times is not None
    np.testing.assert_allclose(times, [0.05, 0.025])  # ahead: half; left: a quarter


def test_reader_errors_name_file_and_line(tmp_path: Path) -> None:
    drive = _write_raw_fixture(tmp_path / "a")
    (drive / "oxts" / "data" / "0000000001.txt").write_text("1 2 3\n")
    with pytest.raises(InputFormatError, match=r"0000000001\.txt:1: 3 columns"):
        read_lio_sequence(drive)
    drive = _write_raw_fixture(tmp_path / "b")
    (drive / "oxts" / "timestamps.txt").write_text("2011-09-26 13:02:25.96\nyesterday\n")
    with pytest.raises(InputFormatError, match=r"oxts/timestamps\.txt:2:"):
        read_lio_sequence(drive)
    drive = _write_raw_fixture(tmp_path / "c")
    (drive.parent / "calib_imu_to_velo.txt").write_text("R: 1 0 0\n")
    with pytest.raises(InputFormatError, match=r"calib_imu_to_velo\.txt:1: R needs 9"):
        read_lio_sequence(drive)
    drive = _write_raw_fixture(tmp_path / "d")
    (drive / "velodyne_points" / "data" / "0000000002.bin").unlink()
    with pytest.raises(InputFormatError, match=r"timestamps\.txt: 3 times but 2 scans"):
        read_lio_sequence(drive)
    with pytest.raises(InputFormatError, match="neither a KITTI-style"):
        read_lio_sequence(tmp_path)
    out = _simulate(tmp_path, "drive", frames=2)
    (out / "imu.csv").write_text("t_s,acc_x\n0.0,x\n")
    with pytest.raises(InputFormatError, match=r"imu\.csv:2:"):
        read_lio_sequence(out)


@pytest.mark.parametrize(
    ("args", "expected"),
    [
        (["--poses", "{missing}"], "file not found"),
        (["--poses", "{bad}"], "bad.txt:2:"),
        (["--poses", "{good}", "--frames", "0"], "--frames: 0"),
        (["--poses", "{good}", "--frames", "100000"], "--frames: 100000 sweeps do not fit"),
        (["--poses", "{good}", "--max-seconds", "-1"], "--max-seconds"),
        (["--poses", "{good}", "--seed", "-2"], "--seed"),
    ],
)
def test_simulate_drive_bad_input_exits_2_with_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], args: list[str], expected: str
) -> None:
    good = _write_kitti_poses(tmp_path / "good.txt")
    bad = tmp_path / "bad.txt"
    bad.write_text(good.read_text().splitlines()[0] + "\n1 2 3\n")
    names = {"missing": tmp_path / "none.txt", "bad": bad, "good": good}
    argv = ["simulate-drive", "--out", str(tmp_path / "out")]
    argv += [a.format(**names) for a in args]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and expected in err, err
    assert not (tmp_path / "out").exists()


def test_simulate_drive_refuses_a_foreign_folder(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    good = _write_kitti_poses(tmp_path / "good.txt")
    foreign = tmp_path / "mine"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("keep me")
    argv = ["simulate-drive", "--poses", str(good), "--out", str(foreign), "--frames", "1"]
    assert main(argv) == 2
    assert "not a simulated drive" in capsys.readouterr().err
    assert (foreign / "notes.txt").read_text() == "keep me"


def test_se3_errors_of_known_perturbations() -> None:
    from adaptive_slam.metrics.se3_errors import se3_errors

    t, ref = _lidar_poses()
    g = np.eye(4)
    g[:3, :3] = Rotation.from_euler("xyz", [3, -2, 40], degrees=True).as_matrix()
    g[:3, 3] = (5.0, -3.0, 1.0)
    d = np.eye(4)
    d[:3, :3] = Rotation.from_euler("z", 2.0, degrees=True).as_matrix()
    # another world frame: nothing is wrong
    errors = se3_errors(ref, g @ ref, t)
    for key in ("ATE_T_m", "ATE_R_deg", "ATE_R_origin_deg", "RPE_T_m", "RPE_R_deg"):
        assert errors[key] == pytest.approx(0.0, abs=1e-6), key
    # and a 2° mounting error: positions align exactly, every rotation is 2° off
    errors = se3_errors(ref, g @ ref @ d, t)
    assert errors["ATE_T_m"] == pytest.approx(0.0, abs=1e-6)
    assert errors["ATE_R_deg"] == pytest.approx(2.0, abs=1e-6)
    # a ±0.1 m vertical zig-zag no rigid alignment can take out: ATE_T 0.1 m
    zigzag = ref.copy()
    zigzag[:, 2, 3] += 0.1 * (-1.0) ** np.arange(len(t))
    errors = se3_errors(ref, zigzag, t)
    assert errors["ATE_T_m"] == pytest.approx(0.1, abs=0.005)
    assert errors["ATE_T_percent"] == pytest.approx(
        100 * errors["ATE_T_m"] / errors["path_length_m"]
    )
    assert errors["spread_m"][0] > errors["spread_m"][1] > errors["spread_m"][2]


def test_simulate_drive_command_writes_a_readable_drive(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    good = _write_kitti_poses(tmp_path / "good.txt")
    out = tmp_path / "drives" / "s"
    argv = ["simulate-drive", "--poses", str(good), "--out", str(out), "--max-seconds", "0.25"]
    assert main(argv) == 0
    assert "2 sweeps" in capsys.readouterr().out
    seq = read_lio_sequence(out)
    assert len(seq) == 2 and seq.lidar == LidarModel.spinning64()
    assert sorted(p.name for p in out.iterdir()) == [
        "drive.json",
        "imu.csv",
        "poses.txt",
        "times.txt",
        "velodyne",
    ]
    assert not [p for p in out.parent.iterdir() if p.name.startswith(".")]  # no staging left


def test_kitti_raw_sweep_starts_from_timestamps_start(tmp_path: Path) -> None:
    drive = _write_raw_fixture(tmp_path)
    starts = [
        "2011-09-26 13:02:25.900000000",
        "2011-09-26 13:02:26.010000000",
        "2011-09-26 13:02:26.110000000",
    ]
    (drive / "velodyne_points" / "timestamps_start.txt").write_text("\n".join(starts) + "\n")
    seq = read_lio_sequence(drive)
    np.testing.assert_allclose(seq.stamps, [0.0, 0.11, 0.21], atol=1e-6)
    np.testing.assert_allclose(seq.imu.times[0], 0.064389445, atol=1e-6)
