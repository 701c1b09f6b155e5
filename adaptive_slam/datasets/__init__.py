"""2D laser datasets: CARMEN logs, RPLIDAR CSV scans, ROS 2 bags and Freiburg relations files.

``read_scan_log`` picks the reader from the path: a ROS 2 bag (a folder with ``metadata.yaml``
or a ``.mcap`` / ``.db3`` file, :mod:`.rosbag`), another directory a folder of RPLIDAR CSV scans
(one scan per file), a ``.csv`` file an RPLIDAR CSV, anything else (``.log``, ``.clf``, ``.gz``,
…) a CARMEN log.
"""

from __future__ import annotations

from pathlib import Path

from adaptive_slam.datasets.carmen import read_carmen
from adaptive_slam.datasets.log import ScanLog
from adaptive_slam.datasets.relations import Relations, read_relations, write_relations
from adaptive_slam.datasets.rosbag import is_ros2_bag, read_ros2_bag
from adaptive_slam.datasets.rplidar_csv import read_rplidar_csv, read_rplidar_folder
from adaptive_slam.datasets.scan import LaserScan

__all__ = [
    "LaserScan",
    "Relations",
    "ScanLog",
    "read_carmen",
    "read_relations",
    "read_rplidar_csv",
    "read_rplidar_folder",
    "read_ros2_bag",
    "read_scan_log",
    "write_relations",
]


def read_scan_log(
    path: str | Path,
    *,
    lenient: bool = False,
    scan_topic: str = "/scan",
    odom_topic: str | None = "/odom",
    interpolate_odometry: bool = True,
) -> ScanLog:
    """Read a 2D laser log, choosing the reader from the path (see the module docstring).

    ``lenient`` is passed on: malformed lines are skipped and counted instead of raising
    ``InputFormatError``. The suffix test is case-insensitive. ``scan_topic`` and
    ``odom_topic`` pick a ROS 2 bag's topics (``odom_topic`` empty: no odometry).
    ``interpolate_odometry``: a CARMEN log's odometry from its ODOM stream at each scan's
    timestamp (``False``: the laser lines' own odometry fields; see :func:`read_carmen`).
    """
    path = Path(path)
    if is_ros2_bag(path):
        return read_ros2_bag(path, scan_topic=scan_topic, odom_topic=odom_topic, lenient=lenient)
    if path.is_dir():
        return read_rplidar_folder(path, lenient=lenient)
    if path.suffix.lower() == ".csv":
        return read_rplidar_csv(path, lenient=lenient)
    return read_carmen(path, lenient=lenient, interpolate_odometry=interpolate_odometry)


# 3D LiDAR folders (KITTI-style .bin sequences, PCD/PLY folders)
from adaptive_slam.datasets.kitti import (  # noqa: E402
    KittiFolder,
    camera_to_lidar_poses,
    lidar_to_camera_poses,
    read_calib_tr,
    read_kitti_bin,
    write_kitti_folder,
)
from adaptive_slam.datasets.pointcloud import PointCloudScan  # noqa: E402
from adaptive_slam.datasets.pointcloud_folder import (  # noqa: E402
    PointCloudFolder,
    read_point_cloud_file,
)

__all__ += [
    "KittiFolder",
    "PointCloudFolder",
    "PointCloudScan",
    "camera_to_lidar_poses",
    "lidar_to_camera_poses",
    "read_calib_tr",
    "read_kitti_bin",
    "read_point_cloud_file",
    "write_kitti_folder",
]
