"""3D trajectory files (TUM / KITTI), KITTI LiDAR folders and PCD/PLY folders."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
from numpy.typing import NDArray

from adaptive_slam.datasets.kitti import (
    KittiFolder,
    camera_to_lidar_poses,
    lidar_to_camera_poses,
    read_calib_tr,
    write_kitti_folder,
)
from adaptive_slam.datasets.pointcloud import PointCloudScan
from adaptive_slam.datasets.pointcloud_folder import PointCloudFolder
from adaptive_slam.errors import InputFormatError
from adaptive_slam.geometry import se3
from adaptive_slam.geometry.trajectory3d import (
    Trajectory3D,
    read_kitti_poses,
    read_times,
    read_tum3d,
)
from adaptive_slam.paths import data_path

FloatArray = NDArray[np.float64]

NO_DATA = "shared data not found: set ADAPTIVE_SLAM_DATA"
#: velodyne → camera 0 of KITTI sequences 00–02 (shared data README), row-major 3×4
KITTI_TR = (
    "4.276802385584e-04 -9.999672484946e-01 -8.084491683471e-03 -1.198459927713e-02 "
    "-7.210626507497e-03 8.081198471645e-03 -9.999413164504e-01 -5.403984729748e-02 "
    "9.999738645903e-01 4.859485810390e-04 -7.206933692422e-03 -2.921968648686e-01"
)


def random_poses(n: int, seed: int = 0) -> FloatArray:
    rng = np.random.default_rng(seed)
    return se3.from_xyz_ypr(
        rng.uniform(-50, 50, (n, 3)),
        rng.uniform(-np.pi, np.pi, n),
        rng.uniform(-0.3, 0.3, n),
        rng.uniform(-0.3, 0.3, n),
    )


def random_scans(n: int, seed: int = 0, with_intensity: bool = True) -> list[PointCloudScan]:
    rng = np.random.default_rng(seed)
    scans = []
    for i in range(n):
        k = int(rng.integers(50, 200))
        intensity = rng.uniform(0, 255, k).astype(np.float32) if with_intensity else None
        scans.append(
            PointCloudScan(
                rng.normal(0, 20, (k, 3)),
                stamp=0.1 * i + 3.0,
                index=i,
                times=np.linspace(0, 0.1, k),
                intensity=intensity,
            )
        )
    return scans


# --------------------------------------------------------------------------------------------------
# trajectory files


def test_tum_and_kitti_round_trip(tmp_path: Path) -> None:
    poses = random_poses(20)
    traj = Trajectory3D(np.arange(20, dtype=np.float64) * 0.1 + 100.0, poses)
    traj.write_tum(tmp_path / "t.tum")
    back = read_tum3d(tmp_path / "t.tum")
    np.testing.assert_allclose(back.times, traj.times, atol=1e-9)
    np.testing.assert_allclose(back.poses, poses, atol=1e-6)
    traj.write_kitti(tmp_path / "k.txt")
    assert len((tmp_path / "k.txt").read_text().splitlines()[0].split()) == 12
    back = read_kitti_poses(tmp_path / "k.txt", times=traj.times)
    np.testing.assert_allclose(back.poses, poses, atol=1e-9)
    np.testing.assert_allclose(back.times, traj.times)
    # without times: 10 Hz from 0; with the time column: the file's times
    assert read_kitti_poses(tmp_path / "k.txt").times[3] == pytest.approx(0.3)
    traj.write_kitti(tmp_path / "k13.txt", with_times=True)
    np.testing.assert_allclose(read_kitti_poses(tmp_path / "k13.txt").times, traj.times)
    # helpers
    assert traj.positions.shape == (20, 3)
    np.testing.assert_allclose(traj.yaw, se3.ypr(poses)[:, 0], atol=1e-12)
    assert traj.path_length_m > 0


def test_trajectory_readers_name_file_and_line(tmp_path: Path) -> None:
    path = tmp_path / "bad.txt"
    rows = random_poses(4)[:, :3, :].reshape(4, 12)
    lines = [" ".join(f"{v:.6f}" for v in r) for r in rows]
    lines[2] = lines[2].replace(lines[2].split()[5], "x1.2", 1)
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(InputFormatError, match=r"bad\.txt:3: non-numeric"):
        read_kitti_poses(path)
    path.write_text("1 2 3\n")
    with pytest.raises(InputFormatError, match=r"bad\.txt:1: 3 columns"):
        read_kitti_poses(path)
    path.write_text("# t x y z qx qy qz qw\n0 1 2 3 0 0 0 1\n0.1 1 2 3 0 0 0 0\n")
    with pytest.raises(InputFormatError, match=r"bad\.txt:3: zero-norm quaternion"):
        read_tum3d(path)
    times = tmp_path / "times.txt"
    times.write_text("0.0\n0.1\nabc\n")
    with pytest.raises(InputFormatError, match=r"times\.txt:3"):
        read_times(times)
    times.write_text("0.0\n0.1\n")
    path.write_text("\n".join(" ".join(f"{v:.6f}" for v in r) for r in rows) + "\n")
    with pytest.raises(InputFormatError, match=r"bad\.txt: 4 poses but 2 times in .*times\.txt"):
        read_kitti_poses(path, times=times)
    with pytest.raises(InputFormatError, match="file not found"):
        read_tum3d(tmp_path / "missing.tum")


# --------------------------------------------------------------------------------------------------
# KITTI folders


def test_kitti_folder_round_trip(tmp_path: Path) -> None:
    scans = random_scans(4)
    poses = random_poses(4, seed=1)
    folder = write_kitti_folder(tmp_path / "seq", scans, poses)
    assert sorted(p.name for p in (folder / "velodyne").iterdir()) == [
        f"{i:06d}.bin" for i in range(4)
    ]
    assert (folder / "velodyne" / "000002.bin").stat().st_size == 16 * len(scans[2])
    reader = KittiFolder(folder)
    assert len(reader) == 4
    assert reader.poses is not None
    np.testing.assert_allclose(reader.poses, poses, atol=1e-6)
    np.testing.assert_allclose(reader.times, [s.stamp for s in scans], atol=1e-9)
    for orig, back in zip(scans, reader, strict=True):
        np.testing.assert_array_equal(back.points, orig.points.astype(np.float32))
        assert orig.intensity is not None and back.intensity is not None
        np.testing.assert_array_equal(back.intensity, orig.intensity)
        assert back.times is None and back.ring is None  # not stored in a .bin
        assert back.stamp == pytest.approx(orig.stamp)
    assert reader[-1].index == 3
    with pytest.raises(IndexError):
        reader[4]
    # no temporary folders left beside the target
    assert [p.name for p in tmp_path.iterdir()] == ["seq"]


def test_kitti_folder_missing_intensity_times_and_no_poses(tmp_path: Path) -> None:
    scans = random_scans(2, with_intensity=False)
    folder = write_kitti_folder(tmp_path / "seq", scans, times=[10.0, 10.5])
    reader = KittiFolder(folder)
    assert reader.poses is None
    np.testing.assert_allclose(reader.times, [10.0, 10.5])
    first = reader[0]
    assert first.intensity is not None and np.all(first.intensity == 0.0)


def test_kitti_folder_refuses_to_overwrite_and_is_atomic(tmp_path: Path) -> None:
    target = tmp_path / "seq"
    write_kitti_folder(target, random_scans(2), random_poses(2))
    with pytest.raises(FileExistsError, match="not empty"):
        write_kitti_folder(target, random_scans(3))
    assert len(KittiFolder(target)) == 2
    write_kitti_folder(target, random_scans(3, seed=5), overwrite=True)
    replaced = KittiFolder(target)
    assert len(replaced) == 3 and replaced.poses is None
    # a failure half-way (wrong pose count) leaves the old folder and no temporary one
    with pytest.raises(ValueError, match="poses must have shape"):
        write_kitti_folder(target, random_scans(2), random_poses(5), overwrite=True)
    assert len(KittiFolder(target)) == 3
    assert [p.name for p in tmp_path.iterdir()] == ["seq"]
    # an empty existing folder is fine
    (tmp_path / "empty").mkdir()
    write_kitti_folder(tmp_path / "empty", random_scans(1))
    assert len(KittiFolder(tmp_path / "empty")) == 1


def test_kitti_folder_errors_name_the_files(tmp_path: Path) -> None:
    folder = write_kitti_folder(tmp_path / "seq", random_scans(3), random_poses(3))
    bin_path = folder / "velodyne" / "000001.bin"
    bin_path.write_bytes(bin_path.read_bytes()[:-6])
    reader = KittiFolder(folder)
    with pytest.raises(InputFormatError, match=r"000001\.bin: size .* not a multiple of 16"):
        reader[1]
    # three scans, two poses: both files named
    poses_txt = folder / "poses.txt"
    poses_txt.write_text("\n".join(poses_txt.read_text().splitlines()[:2]) + "\n")
    with pytest.raises(InputFormatError, match=r"poses\.txt: 2 poses but 3 scans in .*velodyne"):
        KittiFolder(folder)
    poses_txt.unlink()
    times_txt = folder / "times.txt"
    times_txt.write_text("0.0\n0.1\nnot-a-time\n")
    with pytest.raises(InputFormatError, match=r"times\.txt:3: non-numeric"):
        KittiFolder(folder)
    times_txt.write_text("0.0\n0.1\n")
    with pytest.raises(InputFormatError, match=r"times\.txt: 2 times but 3 scans"):
        KittiFolder(folder)
    with pytest.raises(InputFormatError, match="no velodyne"):
        KittiFolder(tmp_path)


def test_kitti_camera_poses_converted_with_calib(tmp_path: Path) -> None:
    """A real-layout sequence: camera-0 poses elsewhere, ``calib.txt`` with ``Tr``."""
    lidar_poses = random_poses(3, seed=2)
    lidar_poses = se3.inverse(lidar_poses[0]) @ lidar_poses  # KITTI: first pose the identity
    tr = np.array([float(v) for v in KITTI_TR.split()])
    seq = write_kitti_folder(tmp_path / "sequences" / "00", random_scans(3))
    (seq / "calib.txt").write_text(f"P0: {' '.join(['0'] * 12)}\nTr: {KITTI_TR}\n")
    cam = lidar_to_camera_poses(lidar_poses, tr)
    (tmp_path / "poses").mkdir()
    Trajectory3D(np.zeros(3), cam).write_kitti(tmp_path / "poses" / "00.txt")
    reader = KittiFolder(seq, poses_path=tmp_path / "poses" / "00.txt")
    assert reader.tr_velo_to_cam is not None
    np.testing.assert_allclose(reader.tr_velo_to_cam[:3].reshape(-1), tr)
    assert reader.poses is not None
    np.testing.assert_allclose(reader.poses, lidar_poses, atol=1e-9)
    # the camera frame looks along z: a LiDAR step along +x is a camera step along +z
    step = se3.from_xyz_ypr([1.0, 0.0, 0.0], 0.0)[None]
    assert lidar_to_camera_poses(step, tr)[0, :3, 3] == pytest.approx([0.0, 0.0, 1.0], abs=0.02)
    (seq / "calib.txt").write_text("Tr: 1 2 3\n")
    with pytest.raises(InputFormatError, match=r"calib\.txt:1: Tr needs 12"):
        read_calib_tr(seq / "calib.txt")


@pytest.mark.data
def test_real_kitti_camera_poses_move_forward_in_lidar_frame(tmp_path: Path) -> None:
    path = data_path("kitti-poses", "00.txt")
    if path is None:
        pytest.skip(NO_DATA)
    cam = read_kitti_poses(path)  # 13 columns: the time column is dropped
    assert len(cam) == 4541
    assert cam.times[1] == pytest.approx(0.1037359)
    tr = read_tr_from_text(tmp_path)
    lidar = camera_to_lidar_poses(cam.poses, tr)
    np.testing.assert_allclose(lidar[0], np.eye(4), atol=1e-6)
    steps = np.diff(lidar[:11, :3, 3], axis=0)
    # the car drives forward: each 0.1 s step is ≈ 0.86 m along +x of the LiDAR frame, with
    # small sideways (≤ 6 %) and vertical (≤ 3 %) parts
    assert np.all(steps[:, 0] > 0.8)
    assert np.all(np.abs(steps[:, 1]) < 0.06 * steps[:, 0])
    assert np.all(np.abs(steps[:, 2]) < 0.03 * steps[:, 0])
    # in the camera frame the same steps run along +z
    cam_steps = np.diff(cam.poses[:11, :3, 3], axis=0)
    assert np.all(cam_steps[:, 2] > 0.8)


def read_tr_from_text(tmp_path: Path) -> FloatArray:
    calib = tmp_path / "calib.txt"
    calib.write_text(f"Tr: {KITTI_TR}\n")
    tr = read_calib_tr(calib)
    assert tr is not None
    return tr


# --------------------------------------------------------------------------------------------------
# PCD / PLY folders


def write_cloud(path: Path, points: FloatArray, intensity: FloatArray | None) -> None:
    import open3d as o3d

    cloud = o3d.t.geometry.PointCloud(o3d.core.Tensor.from_numpy(points.astype(np.float32)))
    if intensity is not None:
        column = np.ascontiguousarray(intensity.astype(np.float32).reshape(-1, 1))
        cloud.point.intensity = o3d.core.Tensor.from_numpy(column)
    assert o3d.t.io.write_point_cloud(path, cloud)


def test_pointcloud_folder_pcd_ply_nan_and_order(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    clouds = {}
    for stem, suffix in (("2", ".pcd"), ("10", ".ply"), ("9", ".pcd")):
        pts = rng.normal(0, 10, (100, 3))
        pts[[5, 17]] = np.nan
        if suffix == ".pcd":
            pts[30, 1] = np.inf  # PLY (RPly) cannot store inf
        clouds[stem] = pts
        write_cloud(tmp_path / f"{stem}{suffix}", pts, np.arange(100.0))
    (tmp_path / "notes.txt").write_text("not a cloud\n")
    folder = PointCloudFolder(tmp_path)
    assert [p.name for p in folder.files] == ["2.pcd", "9.pcd", "10.ply"]
    np.testing.assert_allclose(folder.times, [2.0, 9.0, 10.0])
    assert folder.poses is None
    scans = list(folder)
    assert [len(s) for s in scans] == [97, 97, 98]
    assert folder.n_nonfinite == 3 + 3 + 2
    for scan, stem in zip(scans, ["2", "9", "10"], strict=True):
        finite = np.all(np.isfinite(clouds[stem]), axis=1)
        np.testing.assert_allclose(scan.points, clouds[stem][finite], rtol=1e-6, atol=1e-5)
        assert scan.intensity is not None
        np.testing.assert_array_equal(scan.intensity, np.arange(100.0)[finite])
    assert scans[2].index == 2 and scans[2].stamp == pytest.approx(10.0)
    # a pattern selects files; non-numeric stems fall back to index / 10 Hz
    write_cloud(tmp_path / "b.ply", clouds["2"][:10], None)
    write_cloud(tmp_path / "a.ply", clouds["2"][:10], None)
    only_ply = PointCloudFolder(tmp_path, pattern="[ab].ply")
    assert [p.name for p in only_ply.files] == ["a.ply", "b.ply"]
    np.testing.assert_allclose(only_ply.times, [0.0, 0.1])
    assert only_ply[0].intensity is None


def test_pointcloud_folder_times_poses_and_unreadable_files(tmp_path: Path) -> None:
    pts = np.random.default_rng(1).normal(0, 5, (50, 3))
    for i in range(3):
        write_cloud(tmp_path / f"{i:06d}.pcd", pts + i, None)
    (tmp_path / "times.txt").write_text("5.0\n5.1\n5.2\n")
    poses = random_poses(3)
    Trajectory3D(np.zeros(3), poses).write_kitti(tmp_path / "poses.txt")
    folder = PointCloudFolder(tmp_path)
    np.testing.assert_allclose(folder.times, [5.0, 5.1, 5.2])
    assert folder.poses is not None
    np.testing.assert_allclose(folder.poses, poses, atol=1e-9)
    assert folder[1].stamp == pytest.approx(5.1)
    # a truncated file: Open3D reads fewer points than declared
    bad = tmp_path / "000001.pcd"
    bad.write_bytes(bad.read_bytes()[:-100])
    with pytest.raises(InputFormatError, match=re.escape(str(bad)) + ": Open3D read 0 of the 50"):
        folder[1]
    bad.write_text("garbage\n")
    with pytest.raises(InputFormatError, match=r"000001\.pcd: not a readable point cloud"):
        folder[1]
    (tmp_path / "times.txt").write_text("5.0\n5.1\n")
    with pytest.raises(InputFormatError, match=r"times\.txt: 2 times but 3 point clouds"):
        PointCloudFolder(tmp_path)


@pytest.mark.data
def test_real_lidar_pair() -> None:
    folder_path = data_path("lidar3d-pair")
    if folder_path is None:
        pytest.skip(NO_DATA)
    folder = PointCloudFolder(folder_path)
    assert [p.name for p in folder.files] == ["251370668.pcd", "251371071.pcd"]
    scans = list(folder)
    assert [len(s) for s in scans] == [69088, 69792]
    assert folder.n_nonfinite == 0
    for scan in scans:
        assert scan.intensity is not None and scan.intensity.max() > 0
        extent = np.ptp(scan.points, axis=0)
        assert 20.0 < extent[:2].max() < 200.0  # an outdoor sweep tens of metres across
    assert scans[1].stamp - scans[0].stamp == pytest.approx(403.0)  # numeric stems
