"""ROS 2 bags (sqlite3 ``.db3`` or ``.mcap``, a bag folder or one storage file): the
``sensor_msgs/msg/LaserScan`` messages of one topic as scans, with the ``nav_msgs/msg/Odometry``
of another interpolated at each scan's time. Read with the ``rosbags`` library (no ROS needed).

Each scan keeps the bag's order (the recording order) and its header stamp as timestamp (the
bag's receive time where the stamp is zero); its beam angles are ``angle_min + i ·
angle_increment``, ranges at or beyond ``range_max`` are "no return" (``max_range_m``) and
ranges below ``range_min`` become ``-inf`` (REP 117's "too close"), dropped and counted by the
SLAM's range filter like every other non-finite range. ``intensities`` of the same length are
the scan's ``quality``. The odometry pose (x, y and the yaw of its quaternion) is linearly
interpolated at the scan's time between the two odometry messages around it (the yaw along the
shorter way round); a scan outside the odometry's time span gets none. The odometry is the
pose of the odometry message's ``child_frame_id`` (the robot's base), as in a CARMEN log; the
laser's mounting offset (``/tf_static``) is not applied.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from adaptive_slam.datasets.log import ScanLog
from adaptive_slam.datasets.scan import LaserScan
from adaptive_slam.errors import InputFormatError

FloatArray = NDArray[np.float64]

SCAN_TYPE = "sensor_msgs/msg/LaserScan"
ODOM_TYPE = "nav_msgs/msg/Odometry"
#: Storage files ``rosbags`` reads without a bag folder.
BAG_SUFFIXES = (".mcap", ".db3")


def is_ros2_bag(path: str | Path) -> bool:
    """Whether ``path`` names a ROS 2 bag: a folder with ``metadata.yaml`` or holding a storage
    file, or a ``.mcap`` / ``.db3`` file."""
    path = Path(path)
    if not path.is_dir():
        return path.suffix.lower() in BAG_SUFFIXES
    try:
        return (path / "metadata.yaml").is_file() or any(
            p.suffix.lower() in BAG_SUFFIXES for p in path.iterdir()
        )
    except OSError:  # an unreadable folder: the folder reader names it
        return False


def read_ros2_bag(
    path: str | Path,
    *,
    scan_topic: str = "/scan",
    odom_topic: str | None = "/odom",
    lenient: bool = False,
) -> ScanLog:
    """The LaserScans of ``scan_topic`` with the odometry of ``odom_topic`` (``None`` or ``""``:
    no odometry); see the module docstring.

    Raises ``InputFormatError`` naming the bag for a missing or unreadable bag, a topic it does
    not have (or of another message type) and a message that does not deserialize or holds no
    usable scan (naming the topic and message number; ``lenient`` skips and counts those in
    ``n_malformed_lines`` instead)."""
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    path = Path(path)
    if not path.exists():
        raise InputFormatError(path, None, "ROS 2 bag not found")
    if path.is_dir() and not (path / "metadata.yaml").is_file():
        raise InputFormatError(
            path, None, "ROS 2 bag folder without metadata.yaml; pass its .mcap or .db3 file"
        )
    typestore = get_typestore(Stores.ROS2_HUMBLE)  # LaserScan and Odometry: one definition
    topics = [scan_topic] + ([odom_topic] if odom_topic else [])
    try:
        reader = Reader(path)
        reader.open()
    except Exception as exc:  # rosbags raises its own, sqlite3's, mcap's and OS errors
        raise InputFormatError(path, None, f"not a readable ROS 2 bag ({_reason(exc)})") from None
    n_bad = 0
    scans: list[LaserScan] = []
    odom: list[tuple[float, float, float, float]] = []
    try:
        by_topic = {c.topic: c for c in reader.connections}
        wanted = {SCAN_TYPE: scan_topic, ODOM_TYPE: odom_topic}
        for msgtype, topic in wanted.items():
            if not topic:
                continue
            if topic not in by_topic:
                have = ", ".join(f"{c.topic} ({c.msgtype})" for c in reader.connections)
                raise InputFormatError(
                    path, None, f"no topic {topic!r} in the bag (it has: {have or 'no topics'})"
                )
            if by_topic[topic].msgtype != msgtype:
                raise InputFormatError(
                    path, None, f"topic {topic!r} is {by_topic[topic].msgtype}, not {msgtype}"
                )
        connections = [c for c in reader.connections if c.topic in topics]
        counts = dict.fromkeys(topics, 0)
        try:
            for conn, bag_ns, raw in reader.messages(connections=connections):
                counts[conn.topic] += 1
                where = f"message {counts[conn.topic]} on {conn.topic}"
                try:
                    msg: Any = typestore.deserialize_cdr(raw, conn.msgtype)
                    if conn.topic == scan_topic:
                        scans.append(_scan(msg, bag_ns, len(scans), f"{path} {where}"))
                    else:
                        odom.append(_odometry(msg, bag_ns))
                except Exception as exc:  # a message rosbags cannot decode, or no scan in it
                    if not lenient:
                        raise InputFormatError(path, None, f"{where}: {_reason(exc)}") from None
                    n_bad += 1
        except InputFormatError:
            raise
        except Exception as exc:  # a damaged storage file part way through
            raise InputFormatError(path, None, f"unreadable ROS 2 bag ({_reason(exc)})") from None
    finally:
        reader.close()
    if not scans:
        raise InputFormatError(path, None, f"no LaserScan message on {scan_topic!r}")
    if odom:
        _attach_odometry(scans, np.asarray(odom, dtype=float))
    n_invalid = sum(int((~np.isfinite(s.ranges)).sum()) for s in scans)
    return ScanLog(scans=scans, path=path, n_malformed_lines=n_bad, n_invalid_beams=n_invalid)


def _reason(exc: BaseException) -> str:
    if isinstance(exc, MemoryError):  # a damaged length field asks for a giant buffer
        return "MemoryError: a record length beyond memory, the file is damaged"
    text = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def _stamp(msg: Any, bag_ns: int) -> float:
    stamp = msg.header.stamp
    if stamp.sec == 0 and stamp.nanosec == 0:
        return bag_ns * 1e-9
    return float(stamp.sec) + float(stamp.nanosec) * 1e-9


def _scan(msg: Any, bag_ns: int, index: int, source: str) -> LaserScan:
    ranges = np.asarray(msg.ranges, dtype=float)
    if not len(ranges):
        raise ValueError("LaserScan without ranges")
    a0, step = float(msg.angle_min), float(msg.angle_increment)
    if not (np.isfinite(a0) and np.isfinite(step) and step != 0.0):
        raise ValueError(f"angle_min={a0:g}, angle_increment={step:g}: no beam angles")
    r_min, r_max = float(msg.range_min), float(msg.range_max)
    with np.errstate(invalid="ignore"):
        ranges[np.isfinite(r_min) & (ranges < r_min)] = -np.inf
    intensities = np.asarray(msg.intensities, dtype=float)
    return LaserScan(
        ranges=ranges,
        angles=a0 + step * np.arange(len(ranges), dtype=np.float64),
        timestamp=_stamp(msg, bag_ns),
        quality=intensities if len(intensities) == len(ranges) else None,
        max_range_m=r_max if np.isfinite(r_max) and r_max > 0 else float("inf"),
        index=index,
        source=source,
    )


def _odometry(msg: Any, bag_ns: int) -> tuple[float, float, float, float]:
    p, q = msg.pose.pose.position, msg.pose.pose.orientation
    yaw = np.arctan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))
    row = (_stamp(msg, bag_ns), float(p.x), float(p.y), float(yaw))
    if not np.all(np.isfinite(row)):
        raise ValueError("NaN or infinite odometry pose")
    return row


def interpolate_poses(times: FloatArray, poses: FloatArray, at: FloatArray) -> FloatArray:
    """Poses (M, 3) at times ``at``: linear in x, y and (the shorter way round) in yaw between
    the poses (N, 3) at ``times`` around each; NaN rows outside ``[times[0], times[-1]]``.
    ``times`` are sorted here (stably); of equal times the first pose counts."""
    order = np.argsort(times, kind="stable")
    t, p = np.asarray(times, dtype=float)[order], np.asarray(poses, dtype=float)[order]
    t, first = np.unique(t, return_index=True)
    p = p[first]
    at = np.asarray(at, dtype=float)
    out = np.full((len(at), 3), np.nan)
    inside = (at >= t[0]) & (at <= t[-1])
    yaw = np.unwrap(p[:, 2])
    for k in range(2):
        out[inside, k] = np.interp(at[inside], t, p[:, k])
    out[inside, 2] = np.interp(at[inside], t, yaw)
    out[:, 2] = np.arctan2(np.sin(out[:, 2]), np.cos(out[:, 2]))
    return out


def _attach_odometry(scans: list[LaserScan], odom: FloatArray) -> None:
    at = np.array([s.timestamp for s in scans], dtype=float)
    poses = interpolate_poses(odom[:, 0], odom[:, 1:], at)
    for scan, pose in zip(scans, poses, strict=True):
        if np.all(np.isfinite(pose)):
            scan.odometry = pose
