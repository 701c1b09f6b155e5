"""ROS 2 bags as input of ``slam2d`` (``adaptive_slam.datasets.rosbag``).

The fixture bags are written here with rosbags' own writer: 40 scans of the simulated room
(360 beams, "no return" as +inf as ROS drivers publish it) on ``/scan`` and the simulated wheel
odometry on ``/odom`` at twice the scan rate (at every scan's time and half-way between), each
message serialized with rosbags' typestore."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from adaptive_slam.cli import main
from adaptive_slam.datasets import read_scan_log
from adaptive_slam.datasets.rosbag import interpolate_poses, read_ros2_bag
from adaptive_slam.errors import InputFormatError
from adaptive_slam.geometry.trajectory import Trajectory2D, read_trajectory, write_tum
from adaptive_slam.metrics import ate
from adaptive_slam.sim import SimulatedRun, make_room, simulate_run

N_SCANS = 40
T0 = 1_700_000_000.25  # a wall-clock epoch, as real bags carry


@pytest.fixture(scope="module")
def room() -> SimulatedRun:
    return simulate_run(make_room(0), n_scans=N_SCANS, seed=0, start_time_s=T0)


def _stamp(ts: Any, t: float) -> Any:
    sec = int(np.floor(t))
    return ts.types["builtin_interfaces/msg/Time"](sec=sec, nanosec=round((t - sec) * 1e9))


def _header(ts: Any, t: float, frame: str) -> Any:
    return ts.types["std_msgs/msg/Header"](stamp=_stamp(ts, t), frame_id=frame)


def _scan_msg(ts: Any, run: SimulatedRun, k: int) -> Any:
    scan = run.scans[k]
    ranges = np.where(scan.ranges > 0, scan.ranges, np.inf).astype(np.float32)
    step = run.sensor.angle_step_rad
    return ts.types["sensor_msgs/msg/LaserScan"](
        header=_header(ts, scan.timestamp, "laser"),
        angle_min=0.0,
        angle_max=float(step * (len(ranges) - 1)),
        angle_increment=float(step),
        time_increment=0.0,
        scan_time=0.4,
        range_min=float(run.sensor.min_range_m),
        range_max=float(run.sensor.max_range_m),
        ranges=ranges,
        intensities=np.asarray(scan.quality, dtype=np.float32),
    )


def _odom_msg(ts: Any, t: float, pose: np.ndarray) -> Any:
    T = ts.types
    point = T["geometry_msgs/msg/Point"](x=float(pose[0]), y=float(pose[1]), z=0.0)
    quat = T["geometry_msgs/msg/Quaternion"](
        x=0.0, y=0.0, z=float(np.sin(pose[2] / 2)), w=float(np.cos(pose[2] / 2))
    )
    zero = T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)
    return T["nav_msgs/msg/Odometry"](
        header=_header(ts, t, "odom"),
        child_frame_id="base_link",
        pose=T["geometry_msgs/msg/PoseWithCovariance"](
            pose=T["geometry_msgs/msg/Pose"](position=point, orientation=quat),
            covariance=np.zeros(36),
        ),
        twist=T["geometry_msgs/msg/TwistWithCovariance"](
            twist=T["geometry_msgs/msg/Twist"](linear=zero, angular=zero),
            covariance=np.zeros(36),
        ),
    )


def odometry_stream(run: SimulatedRun) -> tuple[np.ndarray, np.ndarray]:
    """The odometry at every scan's time and half-way between (linear, yaw the short way)."""
    t, p = run.odometry.timestamps, run.odometry.poses
    mid_t = 0.5 * (t[:-1] + t[1:])
    dyaw = np.arctan2(np.sin(p[1:, 2] - p[:-1, 2]), np.cos(p[1:, 2] - p[:-1, 2]))
    mid = np.column_stack([0.5 * (p[:-1, :2] + p[1:, :2]), p[:-1, 2] + 0.5 * dyaw])
    order = np.argsort(np.concatenate([t, mid_t]), kind="stable")
    return np.concatenate([t, mid_t])[order], np.vstack([p, mid])[order]


def write_bag(path: Path, run: SimulatedRun, storage: str = "sqlite3") -> Path:
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    times, poses = odometry_stream(run)
    with Writer(path, version=9, storage_plugin=plugin) as writer:
        scan_c = writer.add_connection("/scan", "sensor_msgs/msg/LaserScan", typestore=ts)
        odom_c = writer.add_connection("/odom", "nav_msgs/msg/Odometry", typestore=ts)
        messages = [(t, odom_c, _odom_msg(ts, t, p)) for t, p in zip(times, poses, strict=True)]
        messages += [(s.timestamp, scan_c, _scan_msg(ts, run, k)) for k, s in enumerate(run.scans)]
        for t, conn, msg in sorted(messages, key=lambda m: m[0]):
            writer.write(conn, int(round(t * 1e9)), ts.serialize_cdr(msg, conn.msgtype))
    return path


@pytest.fixture(scope="module")
def bag(room: SimulatedRun, tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_bag(tmp_path_factory.mktemp("bags") / "room", room)


@pytest.fixture(scope="module")
def mcap_bag(room: SimulatedRun, tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_bag(tmp_path_factory.mktemp("bags") / "room_mcap", room, storage="mcap")


def check_scans(log: Any, room: SimulatedRun) -> None:
    assert len(log) == N_SCANS and log.n_malformed_lines == 0
    for k, (got, want) in enumerate(zip(log.scans, room.scans, strict=True)):
        assert got.index == k
        assert got.timestamp == pytest.approx(want.timestamp, abs=1e-6)
        np.testing.assert_allclose(got.angles, want.angles, atol=1e-9)
        returned = want.ranges > 0
        np.testing.assert_allclose(got.ranges[returned], want.ranges[returned], rtol=1e-6)
        assert np.all(np.isinf(got.ranges[~returned]))
        assert got.max_range_m == pytest.approx(room.sensor.max_range_m)
        assert got.quality is not None
        np.testing.assert_allclose(got.quality, want.quality)
        # the odometry interpolated at the scan's time: the pose at that time exactly
        assert got.odometry is not None
        np.testing.assert_allclose(got.odometry, want.odometry, atol=1e-6)
        assert got.logged_pose is None


def test_sqlite3_bag_folder_and_its_db3_file_give_the_scans_and_odometry(
    bag: Path, room: SimulatedRun
) -> None:
    check_scans(read_scan_log(bag), room)
    db3 = sorted(bag.glob("*.db3"))
    assert len(db3) == 1
    check_scans(read_scan_log(db3[0]), room)


def test_mcap_bag_gives_the_same_scans(mcap_bag: Path, room: SimulatedRun) -> None:
    check_scans(read_scan_log(mcap_bag), room)
    check_scans(read_scan_log(next(mcap_bag.glob("*.mcap"))), room)


def test_no_odometry_topic_and_ranges_below_range_min(bag: Path, room: SimulatedRun) -> None:
    log = read_ros2_bag(bag, odom_topic="")
    assert all(s.odometry is None for s in log.scans)
    assert log.n_invalid_beams == sum(int((s.ranges == 0).sum()) for s in room.scans)


def test_interpolation_takes_the_short_way_round_and_leaves_outside_times_out() -> None:
    times = np.array([2.0, 0.0, 1.0])  # out of order: sorted here
    poses = np.array([[2.0, 0.0, -3.0], [0.0, 0.0, 0.0], [1.0, 2.0, 3.0]])
    got = interpolate_poses(times, poses, np.array([-0.1, 0.5, 1.5, 2.0, 2.1]))
    assert np.isnan(got[0]).all() and np.isnan(got[4]).all()
    np.testing.assert_allclose(got[1], [0.5, 1.0, 1.5])
    # from 3.0 to -3.0 rad across ±π (0.283 rad), not back through 0 (6 rad)
    np.testing.assert_allclose(got[2, :2], [1.5, 1.0])
    assert abs(abs(got[2, 2]) - np.pi) < 0.01
    np.testing.assert_allclose(got[3], [2.0, 0.0, -3.0])


def test_slam2d_on_a_bag_with_odometry(bag: Path, room: SimulatedRun, tmp_path: Path) -> None:
    truth = tmp_path / "truth.tum"
    write_tum(truth, Trajectory2D(room.ground_truth.timestamps, room.ground_truth.poses))
    out = tmp_path / "out"
    argv = ["slam2d", "--log", str(bag), "--out", str(out), "--no-progress", "--use-odometry"]
    assert main([*argv, "--reference", str(truth)]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["n_scans"] == N_SCANS and metrics["n_skipped_scans"] == 0
    assert metrics["log"] == str(bag)
    # the estimate on the bag's own clock, matched to the simulated truth by time
    assert metrics["ate_rmse_m"] < 0.05  # measured 0.003 m
    assert metrics["groundtruth_poses"] == N_SCANS
    est = read_trajectory(out / "trajectory.tum")
    assert est.timestamps[0] == pytest.approx(T0, abs=1e-6)
    assert ate(room.ground_truth, est).n_pairs == N_SCANS


# --- errors: one line naming the bag or the topic, exit 2, nothing written ----------------------
def run_error(argv: list[str], tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> str:
    out = tmp_path / "out"
    assert main(["slam2d", *argv, "--out", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert not out.exists()
    return err[0]


def test_missing_scan_topic_names_topic_and_bag(
    bag: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    err = run_error(["--log", str(bag), "--scan-topic", "/lidar"], tmp_path, capsys)
    assert str(bag) in err and "'/lidar'" in err and "/scan (sensor_msgs/msg/LaserScan)" in err


def test_missing_odom_topic_names_topic_and_bag(
    bag: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    err = run_error(["--log", str(bag), "--odom-topic", "/wheel_odom"], tmp_path, capsys)
    assert str(bag) in err and "'/wheel_odom'" in err


def test_topic_of_another_type(
    bag: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    err = run_error(["--log", str(bag), "--scan-topic", "/odom"], tmp_path, capsys)
    assert str(bag) in err and "nav_msgs/msg/Odometry, not sensor_msgs/msg/LaserScan" in err


@pytest.mark.parametrize("case", ["garbage_db3", "garbage_mcap", "bad_metadata", "missing"])
def test_malformed_or_missing_bag_is_one_line_naming_it(
    case: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    if case == "garbage_db3":
        path = tmp_path / "scans.db3"
        path.write_bytes(b"not a database\x00" * 20)
    elif case == "garbage_mcap":
        path = tmp_path / "scans.mcap"
        path.write_bytes(b"\x89MCAP0\r\n" + b"\x01" * 50)
    elif case == "bad_metadata":
        path = tmp_path / "bag"
        path.mkdir()
        (path / "metadata.yaml").write_text("rosbag2_bagfile_information: [unclosed\n")
    else:
        path = tmp_path / "absent.mcap"
    err = run_error(["--log", str(path)], tmp_path, capsys)
    assert err.startswith(f"adaptive-slam: error: {path}")


def test_bag_folder_without_metadata_names_it(
    bag: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    folder = tmp_path / "copied"
    folder.mkdir()
    for f in bag.glob("*.db3"):
        (folder / f.name).write_bytes(f.read_bytes())
    err = run_error(["--log", str(folder)], tmp_path, capsys)
    assert str(folder) in err and "metadata.yaml" in err


def test_truncated_storage_file(
    mcap_bag: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    src = next(mcap_bag.glob("*.mcap")).read_bytes()
    path = tmp_path / "cut.mcap"
    path.write_bytes(src[: len(src) // 2])
    err = run_error(["--log", str(path)], tmp_path, capsys)
    assert str(path) in err


def test_a_bag_without_scan_messages(tmp_path: Path) -> None:
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    with Writer(tmp_path / "empty", version=9) as writer:
        writer.add_connection("/scan", "sensor_msgs/msg/LaserScan", typestore=ts)
    with pytest.raises(InputFormatError, match="no LaserScan message on '/scan'"):
        read_ros2_bag(tmp_path / "empty", odom_topic=None)


def test_a_message_that_does_not_deserialize(
    room: SimulatedRun, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    path = tmp_path / "bad"
    with Writer(path, version=9) as writer:
        conn = writer.add_connection("/scan", "sensor_msgs/msg/LaserScan", typestore=ts)
        for k in range(12):
            raw = ts.serialize_cdr(_scan_msg(ts, room, k), conn.msgtype)
            writer.write(conn, k, b"\x00\x01\x00\x00\x07" if k == 3 else raw)
    err = run_error(["--log", str(path), "--odom-topic", ""], tmp_path, capsys)
    assert err.startswith(f"adaptive-slam: error: {path}: message 4 on /scan: ")
    log = read_ros2_bag(path, odom_topic="", lenient=True)  # skipped and counted
    assert len(log) == 11 and log.n_malformed_lines == 1
    assert [s.index for s in log.scans] == list(range(11))
