"""The readers of the project and real-format seed files for fuzzing them (issue 19).

Used by ``tests/test_fuzz_readers.py`` (a fixed number of examples, derandomized) and by
``benchmarks/fuzz_readers.py`` (many more). A mutated input must either parse or raise
:class:`~adaptive_slam.errors.InputFormatError`; anything else is an *escape*.

Seeds are written in each format by this module (the layouts of the real files: a CARMEN
``FLASER`` line of 180 beams, an RPLIDAR CSV, ...) and, where ``../shared/data`` exists, a few real
lines of its files (the first laser and odometry lines of the Intel raw log, the first relations
and KITTI poses, the embedded IMS track) are added.
"""

from __future__ import annotations

import gzip
import io
import itertools
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from adaptive_slam.errors import InputFormatError

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared" / "data"


@dataclass(frozen=True)
class Reader:
    """One reader: the file suffix it expects, its seeds and the calls made on a mutated file."""

    name: str
    suffix: str
    seeds: Callable[[], list[bytes]]
    read: Callable[[Path], Any]


# --- seeds ----------------------------------------------------------------------------------------
def _flaser(n: int, t: float, rng: np.random.Generator) -> str:
    ranges = " ".join(f"{r:.2f}" for r in rng.uniform(0.3, 8.0, n))
    return (
        f"FLASER {n} {ranges} 1.234 -0.567 0.785 1.230 -0.560 0.780 {t:.6f} nohost {t + 0.01:.6f}"
    )


def _shared_lines(path: Path, prefixes: tuple[str, ...], n: int) -> list[str]:
    if not path.is_file():
        return []
    opener = gzip.open if path.suffix == ".gz" else open
    with opener(path, "rt", encoding="utf-8", errors="replace") as fh:  # type: ignore[operator]
        return list(itertools.islice((ln for ln in fh if ln.startswith(prefixes)), n))


def carmen_seeds() -> list[bytes]:
    rng = np.random.default_rng(0)
    lines = [
        "# CARMEN Logfile",
        "PARAM robot_front_laser_max 50.0 nohost 0.0",
        "ODOM 1.0 2.0 0.5 0.1 0.0 0.0 10.000000 nohost 10.001",
        _flaser(180, 10.1, rng),
        _flaser(180, 10.2, rng),
        "ROBOTLASER1 0 -1.5708 3.1416 0.0175 30.0 0.01 0 5 1.0 1.1 1.2 nan 1.4 0 "
        "3.0 4.0 0.25 2.9 4.0 0.25 0.1 0.01 0.5 0.3 0.0 10.3 nohost 10.3",
        "RAWLASER1 0 -0.5 1.0 0.25 12.0 0.01 0 5 1.0 2.0 3.0 4.0 5.0 0 10.4 nohost 10.4",
    ]
    text = "\n".join(lines) + "\n"
    seeds = [text.encode(), gzip.compress(text.encode(), mtime=0)]
    real = _shared_lines(SHARED / "raw2d" / "intel.clf.gz", ("FLASER", "ODOM"), 4)
    if real:
        seeds.append("".join(real).encode())
    return seeds


def rplidar_seeds() -> list[bytes]:
    rows = ["angle,distance,quality,scan_id"]
    rows += [f"{a:.3f},{1000 + 10 * i:.1f},47,{i // 10}" for i, a in enumerate(range(0, 360, 18))]
    plain = [f"{a:.3f},{1500.0 + a:.1f},15" for a in range(0, 360, 30)]
    text = ("\n".join(rows) + "\n").encode()
    return [text, ("\n".join(plain) + "\n").encode(), gzip.compress(text, mtime=0)]


def relations_seeds() -> list[bytes]:
    lines = [
        "1002350500.123 1002350501.456 0.5012 -0.0101 0 0 0 0.0123",
        "1002350501.456 1002350503.001 1.0023 0.2021 0 0 0 -0.1",
        "1002350503.001 1002350503.901 -0.3 0.01 0 0 0 3.1",
    ]
    text = ("\n".join(lines) + "\n").encode()
    seeds = [text, gzip.compress(text, mtime=0)]
    real = sorted((SHARED / "relations").glob("*")) if (SHARED / "relations").is_dir() else []
    if real:
        with open(real[0], encoding="utf-8", errors="replace") as fh:
            seeds.append("".join(itertools.islice(fh, 6)).encode())
    return seeds


def tum_seeds() -> list[bytes]:
    lines = [
        "# t x y z qx qy qz qw",
        "0.0 0 0 0 0 0 0 1",
        "0.1 0.5 0.01 0 0 0 0.0499792 0.99875",
        "0.2 1.0 0.03 0 0 0 0.0998334 0.995004",
    ]
    return [("\n".join(lines) + "\n").encode()]


def kitti_pose_seeds() -> list[bytes]:
    lines = [
        "1 0 0 0 0 1 0 0 0 0 1 0",
        "0.999 -0.0447 0 0.8 0.0447 0.999 0 0.01 0 0 1 0",
    ]
    seeds = [("\n".join(lines) + "\n").encode()]
    real = _shared_lines(SHARED / "kitti-poses" / "00.txt", tuple("0123456789-"), 3)
    if real:
        seeds.append("".join(real).encode())
    return seeds


def times_seeds() -> list[bytes]:
    return [b"0.000000e+00\n1.036000e-01\n2.072000e-01\n"]


def track_seeds() -> list[bytes]:
    a = np.linspace(0.0, 2.0 * np.pi, 40, endpoint=False)
    rows = "\n".join(f"{60 * np.cos(t):.4f},{30 * np.sin(t):.4f},6.0,6.5" for t in a)
    seeds = [f"# x_m,y_m,w_tr_right_m,w_tr_left_m\n{rows}\n".encode()]
    embedded = ROOT / "adaptive_slam" / "sim" / "tracks" / "IMS.csv"
    if embedded.is_file():
        lines = embedded.read_bytes().splitlines(keepends=True)
        seeds.append(b"".join([lines[0], *lines[1::25]]))  # the real loop, every 25th point
    return seeds


def raceline_seeds() -> list[bytes]:
    a = np.linspace(0.0, 2.0 * np.pi, 30, endpoint=False)
    rows = "\n".join(f"{55 * np.cos(t):.4f},{26 * np.sin(t):.4f}" for t in a)
    return [f"# x_m,y_m\n{rows}\n".encode()]


def kitti_bin_seeds() -> list[bytes]:
    rng = np.random.default_rng(1)
    pts = np.column_stack([rng.normal(0, 20, (64, 3)), rng.uniform(0, 1, 64)]).astype("<f4")
    return [pts.tobytes()]


def calib_seeds() -> list[bytes]:
    tr = "4.276802385584e-04 -9.999672484946e-01 -8.084491683471e-03 -1.198459927713e-02 " \
        "-7.210626507497e-03 8.081198471645e-03 -9.999413164504e-01 -5.403984729748e-02 " \
        "9.999738645903e-01 4.859485810390e-04 -7.206933692422e-03 -2.921968648686e-01"  # fmt: skip
    return [f"P0: 7.18e+02 0 6.07e+02 0 0 7.18e+02 1.85e+02 0 0 0 1 0\nTr: {tr}\n".encode()]


def _cloud_bytes(suffix: str, binary: bool) -> bytes:
    import open3d as o3d

    rng = np.random.default_rng(2)
    cloud = o3d.t.geometry.PointCloud()
    cloud.point.positions = o3d.core.Tensor(rng.normal(0, 5, (24, 3)).astype(np.float32))
    cloud.point.intensity = o3d.core.Tensor(rng.uniform(0, 1, (24, 1)).astype(np.float32))
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / f"seed{suffix}"
        o3d.t.io.write_point_cloud(str(path), cloud, write_ascii=not binary)
        return path.read_bytes()


def pcd_seeds() -> list[bytes]:
    return [_cloud_bytes(".pcd", binary=False), _cloud_bytes(".pcd", binary=True)]


def ply_seeds() -> list[bytes]:
    return [_cloud_bytes(".ply", binary=False), _cloud_bytes(".ply", binary=True)]


# --- the readers ----------------------------------------------------------------------------------
def _carmen(path: Path) -> None:
    from adaptive_slam.datasets import read_carmen

    for lenient in (False, True):
        try:
            read_carmen(path, lenient=lenient)
        except InputFormatError:
            if lenient:
                raise


def _rplidar(path: Path) -> None:
    from adaptive_slam.datasets import read_rplidar_csv

    for lenient in (False, True):
        try:
            read_rplidar_csv(path, lenient=lenient)
        except InputFormatError:
            if lenient:
                raise


def _relations(path: Path) -> None:
    from adaptive_slam.datasets import read_relations

    read_relations(path)


def _trajectory(path: Path) -> None:
    from adaptive_slam.geometry.trajectory import read_trajectory
    from adaptive_slam.geometry.trajectory3d import read_kitti_poses, read_tum3d

    for read in (read_trajectory, read_tum3d, read_kitti_poses):
        try:
            read(path)
        except InputFormatError:
            pass


def _times(path: Path) -> None:
    from adaptive_slam.geometry.trajectory3d import read_times

    read_times(path)


def _track(path: Path) -> None:
    from adaptive_slam.sim.track import read_track

    read_track(path)


def _raceline(path: Path) -> None:
    from adaptive_slam.sim.track import read_raceline

    read_raceline(path)


def _kitti_bin(path: Path) -> None:
    from adaptive_slam.datasets import read_kitti_bin

    read_kitti_bin(path)


def _calib(path: Path) -> None:
    from adaptive_slam.datasets import read_calib_tr

    read_calib_tr(path)


def _point_cloud(path: Path) -> None:
    from adaptive_slam.datasets import read_point_cloud_file

    read_point_cloud_file(path)


def _bag_bytes(storage: str) -> bytes:
    """A tiny ROS 2 bag (three LaserScans of 90 beams and four Odometry messages) written with
    rosbags' own writer, as the bytes of its one storage file."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    std, geo, nav, sen = (
        ts.types["std_msgs/msg/Header"],
        ts.types,
        ts.types["nav_msgs/msg/Odometry"],
        ts.types["sensor_msgs/msg/LaserScan"],
    )
    stamp = ts.types["builtin_interfaces/msg/Time"]

    def header(t: float, frame: str) -> Any:
        return std(stamp=stamp(sec=int(t), nanosec=int(round((t % 1) * 1e9))), frame_id=frame)

    def odom(t: float, x: float) -> Any:
        pose = geo["geometry_msgs/msg/Pose"](
            position=geo["geometry_msgs/msg/Point"](x=x, y=0.0, z=0.0),
            orientation=geo["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
        )
        twist = geo["geometry_msgs/msg/Twist"](
            linear=geo["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0),
            angular=geo["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0),
        )
        return nav(
            header=header(t, "odom"),
            child_frame_id="base_link",
            pose=geo["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36)),
            twist=geo["geometry_msgs/msg/TwistWithCovariance"](
                twist=twist, covariance=np.zeros(36)
            ),
        )

    rng = np.random.default_rng(0)

    def scan(t: float) -> Any:
        return sen(
            header=header(t, "laser"),
            angle_min=-np.pi / 2,
            angle_max=np.pi / 2,
            angle_increment=np.pi / 89,
            time_increment=0.0,
            scan_time=0.1,
            range_min=0.1,
            range_max=12.0,
            ranges=rng.uniform(0.5, 11.0, 90).astype(np.float32),
            intensities=np.zeros(90, np.float32),
        )

    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp) / "bag"
        with Writer(folder, version=9, storage_plugin=plugin) as writer:
            oc = writer.add_connection("/odom", "nav_msgs/msg/Odometry", typestore=ts)
            sc = writer.add_connection("/scan", "sensor_msgs/msg/LaserScan", typestore=ts)
            for k in range(4):
                t = 1.0 + 0.1 * k
                writer.write(oc, int(t * 1e9), ts.serialize_cdr(odom(t, 0.1 * k), oc.msgtype))
                if k < 3:
                    t_s = t + 0.05
                    writer.write(sc, int(t_s * 1e9), ts.serialize_cdr(scan(t_s), sc.msgtype))
        files = [p for p in folder.iterdir() if p.suffix in (".mcap", ".db3")]
        return files[0].read_bytes()


def mcap_seeds() -> list[bytes]:
    return [_bag_bytes("mcap")]


def db3_seeds() -> list[bytes]:
    return [_bag_bytes("sqlite3")]


def _bag(path: Path) -> None:
    from adaptive_slam.datasets.rosbag import read_ros2_bag

    read_ros2_bag(path)


READERS: tuple[Reader, ...] = (
    Reader("carmen", ".log", carmen_seeds, _carmen),
    Reader("rplidar_csv", ".csv", rplidar_seeds, _rplidar),
    Reader("relations", ".relations", relations_seeds, _relations),
    Reader("tum", ".txt", tum_seeds, _trajectory),
    Reader("kitti_poses", ".txt", kitti_pose_seeds, _trajectory),
    Reader("kitti_times", ".txt", times_seeds, _times),
    Reader("track_csv", ".csv", track_seeds, _track),
    Reader("raceline_csv", ".csv", raceline_seeds, _raceline),
    Reader("kitti_bin", ".bin", kitti_bin_seeds, _kitti_bin),
    Reader("kitti_calib", ".txt", calib_seeds, _calib),
    Reader("pcd", ".pcd", pcd_seeds, _point_cloud),
    Reader("ply", ".ply", ply_seeds, _point_cloud),
    Reader("ros2_bag_mcap", ".mcap", mcap_seeds, _bag),
    Reader("ros2_bag_db3", ".db3", db3_seeds, _bag),
)

# --- mutations ------------------------------------------------------------------------------------
#: Tokens a mutation puts in place of a field or inserts: the values a broken or hostile file holds.
TOKENS: tuple[bytes, ...] = (
    b"nan", b"inf", b"-inf", b"-1", b"0", b"-0", b"1e309", b"-1e309", b"1e-320", b"abc", b"",
    b" ", b"\n", b"\r\n", b"\t", b"#", b",", b",,", b"\x00", b"\xff\xfe", b"\xc3", b"9" * 40,
    b"1.5", b"FLASER", b"ODOM", b"0x1f", b"1_000", b"+", b".", b"e5", "\u00e9".encode(),
    b"\x1f\x8b", b"DATA binary", b"POINTS 99999999", b"element vertex -1", b"end_header", b"Tr:",
)  # fmt: skip


def mutation_strategy() -> Any:
    from hypothesis import strategies as st

    where = st.floats(0.0, 1.0, allow_nan=False)
    token = st.sampled_from(TOKENS) | st.binary(min_size=1, max_size=6)
    op = st.one_of(
        st.tuples(st.just("replace_field"), where, token),
        st.tuples(st.just("insert"), where, token),
        st.tuples(st.just("delete"), where, st.integers(1, 12)),
        st.tuples(st.just("truncate"), where, st.just(0)),
        st.tuples(st.just("dup_line"), where, st.just(0)),
        st.tuples(st.just("drop_line"), where, st.just(0)),
        st.tuples(st.just("set_byte"), where, st.integers(0, 255)),
    )
    return st.lists(op, min_size=1, max_size=4)


def mutate(data: bytes, ops: list[tuple[str, float, Any]]) -> bytes:
    """Apply the mutations ``ops`` (kind, position in [0, 1], argument) to ``data`` in order."""
    buf = bytearray(data)
    for kind, where, arg in ops:
        pos = min(int(where * len(buf)), max(len(buf) - 1, 0))
        if kind == "insert":
            buf[pos:pos] = arg
        elif kind == "delete":
            del buf[pos : pos + arg]
        elif kind == "truncate":
            del buf[pos:]
        elif kind == "set_byte" and buf:
            buf[pos] = arg
        elif kind == "replace_field" and buf:
            start = pos
            while start > 0 and buf[start - 1] not in b" \t,\n":
                start -= 1
            end = pos
            while end < len(buf) and buf[end] not in b" \t,\n":
                end += 1
            buf[start:end] = arg
        elif kind in ("dup_line", "drop_line"):
            lines = io.BytesIO(bytes(buf)).readlines()
            if lines:
                i = min(int(where * len(lines)), len(lines) - 1)
                if kind == "dup_line":
                    lines.insert(i, lines[i])
                else:
                    del lines[i]
                buf = bytearray(b"".join(lines))
    return bytes(buf)


def escapes_of(reader: Reader, data: bytes, folder: Path) -> BaseException | None:
    """Write ``data`` as a file for ``reader`` and read it: ``None`` when it parsed or raised
    ``InputFormatError``, else the exception that escaped."""
    path = folder / f"fuzz{reader.suffix}"
    path.write_bytes(data)
    try:
        reader.read(path)
    except InputFormatError:
        return None
    except Exception as exc:  # an escape: what the fuzz test looks for
        return exc
    return None
