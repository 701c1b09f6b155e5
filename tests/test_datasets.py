"""Tests of the 2D laser readers: CARMEN logs, RPLIDAR CSV, Freiburg relations."""

from __future__ import annotations

import gzip
import math
from pathlib import Path

import numpy as np
import pytest

from adaptive_slam.datasets import (
    LaserScan,
    Relations,
    ScanLog,
    read_carmen,
    read_relations,
    read_rplidar_csv,
    read_rplidar_folder,
    read_scan_log,
    write_relations,
)
from adaptive_slam.datasets.carmen import DEFAULT_SICK_MAX_RANGE_M
from adaptive_slam.errors import InputFormatError
from adaptive_slam.paths import data_path

NO_DATA = "shared data not found: set ADAPTIVE_SLAM_DATA"


# ---------------------------------------------------------------------------------------------
# CARMEN helpers


def flaser(
    ranges: list[float] | np.ndarray,
    pose: tuple[float, float, float] = (1.0, 2.0, 0.5),
    odom: tuple[float, float, float] = (1.1, 2.1, 0.6),
    t: float = 10.0,
    kind: str = "FLASER",
) -> str:
    values = " ".join(f"{r:g}" for r in ranges)
    p = " ".join(f"{v:g}" for v in pose)
    o = " ".join(f"{v:g}" for v in odom)
    return f"{kind} {len(ranges)} {values} {p} {o} {t:.6f} myhost {t + 0.001:.6f}"


def robotlaser(ranges: list[float], remissions: list[float], t: float = 5.0) -> str:
    header = "ROBOTLASER1 0 -1.5 3.0 0.5 30.0 0.01 0"
    r = " ".join(f"{v:g}" for v in ranges)
    rem = " ".join(f"{v:g}" for v in remissions)
    laser_pose = "3 4 0.25"
    robot_pose = "2.9 4 0.25"
    rest = "0.1 0.01 0.5 0.3 0.0"
    return (
        f"{header} {len(ranges)} {r} {len(remissions)} {rem} {laser_pose} {robot_pose} {rest} "
        f"{t:.6f} host {t:.6f}"
    )


def rawlaser(ranges: list[float], t: float = 7.0, name: str = "RAWLASER1") -> str:
    header = f"{name} 0 -0.5 1.0 0.25 12.0 0.01 0"
    r = " ".join(f"{v:g}" for v in ranges)
    return f"{header} {len(ranges)} {r} 0 {t:.6f} host {t:.6f}"


def write_log(path: Path, lines: list[str], *, gz: bool = False) -> Path:
    text = "\n".join(lines) + "\n"
    if gz:
        with gzip.open(path, "wt") as handle:
            handle.write(text)
    else:
        path.write_text(text)
    return path


HEADER = [
    "# message formats defined: PARAM SYNC ODOM FLASER RLASER TRUEPOS",
    "PARAM robot_frontlaser_offset 0.0 nohost 0",
    "",
]


# ---------------------------------------------------------------------------------------------
# CARMEN: FLASER


@pytest.mark.parametrize("gz", [False, True])
def test_flaser_180_beams(tmp_path: Path, gz: bool) -> None:
    ranges = np.linspace(1.0, 2.79, 180)
    lines = [
        *HEADER,
        "ODOM 0 0 0 0 0 0 9.0 host 9.0",
        flaser(ranges, t=10.0),
        flaser(ranges, t=11.0),
    ]
    path = write_log(tmp_path / ("a.log.gz" if gz else "a.log"), lines, gz=gz)
    log = read_carmen(path)
    assert isinstance(log, ScanLog)
    assert len(log) == 2
    scan = log.scans[0]
    assert isinstance(scan, LaserScan)
    assert len(scan) == 180
    np.testing.assert_allclose(scan.ranges, ranges, atol=1e-12)
    assert scan.angles[0] == pytest.approx(-math.pi / 2)
    np.testing.assert_allclose(np.diff(scan.angles), math.pi / 180)
    assert scan.angles[-1] == pytest.approx(math.pi / 2 - math.pi / 180)
    assert scan.timestamp == pytest.approx(10.0)
    np.testing.assert_allclose(scan.logged_pose, [1.0, 2.0, 0.5])
    np.testing.assert_allclose(scan.odometry, [1.1, 2.1, 0.6])
    assert scan.quality is None
    assert scan.max_range_m == DEFAULT_SICK_MAX_RANGE_M == 81.0
    assert [s.index for s in log.scans] == [0, 1]
    assert scan.source == f"{path}:5"
    assert log.scans[1].source == f"{path}:6"
    assert log.n_malformed_lines == 0 and log.n_invalid_beams == 0


def test_gzip_detected_by_magic_not_suffix(tmp_path: Path) -> None:
    path = write_log(tmp_path / "compressed.log", [flaser([1.0] * 180)], gz=True)
    assert path.read_bytes()[:2] == b"\x1f\x8b"
    assert len(read_carmen(path).scans[0]) == 180
    plain = write_log(tmp_path / "plain.gz", [flaser([1.0] * 180)])
    assert len(read_carmen(plain).scans[0]) == 180


@pytest.mark.parametrize(
    ("n", "first", "step"), [(181, -90.0, 1.0), (361, -90.0, 0.5), (360, -90.0, 0.5)]
)
def test_flaser_angular_step(tmp_path: Path, n: int, first: float, step: float) -> None:
    path = write_log(tmp_path / "a.log", [flaser([3.0] * n)])
    scan = read_carmen(path).scans[0]
    assert len(scan) == n
    assert scan.angles[0] == pytest.approx(math.radians(first))
    np.testing.assert_allclose(np.diff(scan.angles), math.radians(step))
    if n % 2 == 1:
        assert scan.angles[-1] == pytest.approx(math.pi / 2)


def test_rlaser_and_max_range(tmp_path: Path) -> None:
    lines = [
        "PARAM robot_front_laser_max 80.99 nohost 0",
        "PARAM robot_rear_laser_max 30.5 nohost 0",
        flaser([1.0] * 180),
        flaser([1.0] * 180, kind="RLASER", t=11.0),
    ]
    path = write_log(tmp_path / "a.clf", lines)
    log = read_carmen(path)
    assert [s.max_range_m for s in log.scans] == [80.99, 30.5]
    log = read_carmen(path, max_range_m=40.0)
    assert [s.max_range_m for s in log.scans] == [40.0, 40.0]
    with pytest.raises(ValueError, match="max_range_m"):
        read_carmen(path, max_range_m=-1.0)


def test_robotlaser1(tmp_path: Path) -> None:
    ranges = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0]
    path = write_log(tmp_path / "r.log", [robotlaser(ranges, [9.0] * 7, t=5.0)])
    scan = read_carmen(path).scans[0]
    np.testing.assert_allclose(scan.ranges, ranges)
    np.testing.assert_allclose(scan.angles, -1.5 + 0.5 * np.arange(7))
    np.testing.assert_allclose(scan.logged_pose, [3.0, 4.0, 0.25])
    np.testing.assert_allclose(scan.odometry, [2.9, 4.0, 0.25])
    assert scan.max_range_m == 30.0
    assert scan.timestamp == pytest.approx(5.0)
    assert scan.quality is None  # remissions are not quality


def test_robotlaser1_without_remissions(tmp_path: Path) -> None:
    path = write_log(tmp_path / "r.log", [robotlaser([1.0, 2.0], [])])
    assert len(read_carmen(path).scans[0]) == 2


def test_rawlaser(tmp_path: Path) -> None:
    lines = [rawlaser([1.0, 1.5, 2.0, 2.5, 3.0]), rawlaser([4.0] * 5, t=8.0, name="RAWLASER3")]
    log = read_carmen(write_log(tmp_path / "raw.log", lines))
    assert len(log) == 2
    scan = log.scans[0]
    np.testing.assert_allclose(scan.ranges, [1.0, 1.5, 2.0, 2.5, 3.0])
    np.testing.assert_allclose(scan.angles, [-0.5, -0.25, 0.0, 0.25, 0.5])
    assert scan.max_range_m == 12.0
    assert scan.logged_pose is None and scan.odometry is None
    assert log.scans[1].timestamp == pytest.approx(8.0)
    assert log.logged_trajectory() is None
    assert log.odometry_trajectory() is None


def test_trajectories(tmp_path: Path) -> None:
    lines = [
        flaser([1.0] * 180, pose=(0, 0, 0), odom=(0, 0, 0.1), t=1.0),
        rawlaser([1.0] * 5, t=1.5),
        flaser([1.0] * 180, pose=(1, 0, 0), odom=(1, 0, 0.1), t=2.0),
        flaser([1.0] * 180, pose=(1, 2, 0), odom=(1, 2, 0.1), t=3.0),
    ]
    log = read_carmen(write_log(tmp_path / "a.log", lines))
    traj = log.logged_trajectory()
    assert traj is not None
    np.testing.assert_allclose(traj.timestamps, [1.0, 2.0, 3.0])
    np.testing.assert_allclose(traj.poses, [[0, 0, 0], [1, 0, 0], [1, 2, 0]])
    assert traj.path_length_m == pytest.approx(3.0)
    odom = log.odometry_trajectory()
    assert odom is not None
    np.testing.assert_allclose(odom.poses[:, 2], 0.1)


def test_trajectory_uses_index_when_times_not_increasing(tmp_path: Path) -> None:
    lines = [flaser([1.0] * 180, pose=(i, 0, 0), t=0.0) for i in range(4)]
    log = read_carmen(write_log(tmp_path / "a.log", lines))
    traj = log.logged_trajectory()
    assert traj is not None
    np.testing.assert_allclose(traj.timestamps, [0.0, 1.0, 2.0, 3.0])
    np.testing.assert_allclose(traj.poses[:, 0], [0, 1, 2, 3])


def test_nan_and_inf_ranges_are_kept_and_counted(tmp_path: Path) -> None:
    ranges = [1.0] * 180
    ranges[3] = math.nan
    ranges[10] = math.inf
    line = flaser(ranges).replace(" nan ", " NaN ")
    log = read_carmen(write_log(tmp_path / "a.log", [line, flaser([2.0] * 180)]))
    assert log.n_invalid_beams == 2
    assert np.isnan(log.scans[0].ranges[3])
    assert np.isinf(log.scans[0].ranges[10])
    assert np.count_nonzero(np.isfinite(log.scans[0].ranges)) == 178
    assert log.n_beams == 360


# ---------------------------------------------------------------------------------------------
# CARMEN: errors


def test_malformed_line_names_file_and_line(tmp_path: Path) -> None:
    good = flaser([1.0] * 180)
    short = flaser([1.0] * 179).replace("FLASER 179", "FLASER 180")
    path = write_log(tmp_path / "broken.log", [*HEADER, good, short])
    with pytest.raises(InputFormatError, match=r"broken\.log:5: malformed FLASER") as info:
        read_carmen(path)
    assert info.value.line == 5
    assert info.value.path == path
    assert "expected 190" in str(info.value)


@pytest.mark.parametrize(
    "bad",
    [
        flaser([1.0] * 180).replace(" 1 ", " x ", 1),
        "FLASER 0 1 2 0.5 1.1 2.1 0.6 10.0 host 10.0",
        "FLASER -3 1.0",
        "FLASER abc 1.0 2.0",
        "FLASER",
        flaser([1.0] * 180).replace("myhost", "myhost extra"),
        flaser([1.0] * 180, pose=(math.nan, 0, 0)),
        rawlaser([1.0, 2.0]).replace(" 2 1 2 ", " 3 1 2 "),
        robotlaser([1.0], [1.0]).replace(" 1 1 1 ", " 1 1 2 "),
        "ROBOTLASER1 0 -1.5 3.0",
        rawlaser([1.0, 2.0]).replace(" 12.0 ", " -12.0 "),
    ],
)
def test_malformed_variants_raise_and_lenient_counts(tmp_path: Path, bad: str) -> None:
    path = write_log(tmp_path / "bad.log", [flaser([1.0] * 180), bad, flaser([2.0] * 180)])
    with pytest.raises(InputFormatError, match=r"bad\.log:2: malformed"):
        read_carmen(path)
    log = read_carmen(path, lenient=True)
    assert log.n_malformed_lines == 1
    assert len(log) == 2
    assert [s.index for s in log.scans] == [0, 1]
    assert log.scans[1].source.endswith(":3")
    np.testing.assert_allclose(log.scans[1].ranges, 2.0)


def test_lenient_with_only_malformed_lines_still_fails(tmp_path: Path) -> None:
    path = write_log(tmp_path / "bad.log", ["FLASER 3 1 2", "FLASER x"])
    with pytest.raises(InputFormatError, match="all 2 laser lines are malformed"):
        read_carmen(path, lenient=True)


def test_no_laser_messages(tmp_path: Path) -> None:
    path = write_log(tmp_path / "odom.log", [*HEADER, "ODOM 0 0 0 0 0 0 1.0 host 1.0"])
    with pytest.raises(InputFormatError, match="no laser scans") as info:
        read_carmen(path)
    assert info.value.line is None
    assert "odom.log" in str(info.value)
    empty = write_log(tmp_path / "empty.log.gz", [], gz=True)
    with pytest.raises(
        InputFormatError, match=r"no laser scans \(FLASER, ROBOTLASER1, RAWLASER\*\)"
    ):
        read_carmen(empty)


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(InputFormatError, match="file not found") as info:
        read_carmen(tmp_path / "nope.log")
    assert info.value.path == tmp_path / "nope.log"


def test_malformed_param_max_range(tmp_path: Path) -> None:
    path = write_log(
        tmp_path / "p.log", ["PARAM robot_front_laser_max far nohost 0", flaser([1.0] * 180)]
    )
    with pytest.raises(InputFormatError, match=r"p\.log:1: PARAM robot_front_laser_max"):
        read_carmen(path)
    log = read_carmen(path, lenient=True)
    assert log.n_malformed_lines == 1 and log.scans[0].max_range_m == 81.0


def test_truncated_gzip(tmp_path: Path) -> None:
    path = write_log(tmp_path / "t.log.gz", [flaser([1.0] * 180)] * 200, gz=True)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(InputFormatError, match="cannot read"):
        read_carmen(path)


def test_5k_scans_of_360_beams(tmp_path: Path) -> None:
    # a log of realistic size reads whole (its speed is a benchmark's business, not a test's)
    rng = np.random.default_rng(0)
    line = flaser(np.round(rng.uniform(0.1, 30.0, 360), 2))
    path = write_log(tmp_path / "big.log", [line] * 5000)
    log = read_carmen(path)
    assert len(log) == 5000 and len(log.scans[-1]) == 360


# ---------------------------------------------------------------------------------------------
# RPLIDAR CSV


def test_rplidar_single_scan_without_header(tmp_path: Path) -> None:
    path = tmp_path / "scan.csv"
    path.write_text("0,1000,47\n90,2500,15\n180,0,0\n270,500.5,255\n359,1234,10\n")
    log = read_rplidar_csv(path)
    assert len(log) == 1
    scan = log.scans[0]
    np.testing.assert_allclose(scan.ranges, [1.0, 2.5, 0.0, 0.5005, 1.234])
    expected = [0.0, -math.pi / 2, -math.pi, math.pi / 2, math.radians(1.0)]
    np.testing.assert_allclose(scan.angles, expected, atol=1e-12)
    assert np.all(scan.angles >= -math.pi) and np.all(scan.angles < math.pi)
    assert scan.quality is not None
    np.testing.assert_allclose(scan.quality, [47, 15, 0, 255, 10])
    assert scan.max_range_m == 12.0
    assert scan.timestamp == 0.0 and scan.index == 0
    assert scan.source == f"{path}:1"
    # the point at 90° clockwise lies on the sensor's -y axis (counter-clockwise frame)
    np.testing.assert_allclose(scan.points()[1], [0.0, -2.5], atol=1e-12)


def test_rplidar_scan_id_and_header(tmp_path: Path) -> None:
    path = tmp_path / "multi.csv"
    path.write_text(
        "# logged by test\n"
        "angle_deg,distance_mm,quality,scan_id\n"
        "10,1000,10,7\n"
        "20,1100,11,7\n"
        "30,1200,12,7\n"
        "\n"
        "5,2000,20,3\n"
        "15,2100,21,3\n"
        "0,3000,30,8\n"
    )
    log = read_rplidar_csv(path)
    assert [len(s) for s in log.scans] == [3, 2, 1]
    assert [s.index for s in log.scans] == [0, 1, 2]
    assert [s.timestamp for s in log.scans] == [0.0, 1.0, 2.0]
    np.testing.assert_allclose(log.scans[1].ranges, [2.0, 2.1])
    np.testing.assert_allclose(log.scans[1].angles, np.radians([-5.0, -15.0]))
    assert [s.source.rsplit(":", 1)[1] for s in log.scans] == ["3", "7", "9"]


def test_rplidar_header_in_metres_reordered_without_quality(tmp_path: Path) -> None:
    path = tmp_path / "m.csv"
    path.write_text("Distance_m, Angle\n1.5, 45\n0.25, 315\n")
    scan = read_rplidar_csv(path).scans[0]
    np.testing.assert_allclose(scan.ranges, [1.5, 0.25])
    np.testing.assert_allclose(scan.angles, [-math.pi / 4, math.pi / 4])
    assert scan.quality is None


def test_rplidar_four_columns_without_header(tmp_path: Path) -> None:
    path = tmp_path / "s.csv"
    path.write_text("0,100,1,0\n1,100,1,0\n0,200,1,1\n")
    log = read_rplidar_csv(path)
    assert [len(s) for s in log.scans] == [2, 1]


def test_rplidar_malformed_rows(tmp_path: Path) -> None:
    path = tmp_path / "bad.csv"
    path.write_text(
        "angle,distance,quality\n0,1000,10\n10,abc,10\n20,1000\n30,-5,10\n40,1000,300\n50,900,9\n"
    )
    with pytest.raises(InputFormatError, match=r"bad\.csv:3: malformed row: non-numeric distance"):
        read_rplidar_csv(path)
    log = read_rplidar_csv(path, lenient=True)
    assert log.n_malformed_lines == 4
    np.testing.assert_allclose(log.scans[0].ranges, [1.0, 0.9])


def test_rplidar_nan_distance_counted(tmp_path: Path) -> None:
    path = tmp_path / "n.csv"
    path.write_text("0,nan,0\n1,1000,5\n")
    log = read_rplidar_csv(path)
    assert log.n_invalid_beams == 1
    assert np.isnan(log.scans[0].ranges[0])


def test_rplidar_bad_header_and_empty(tmp_path: Path) -> None:
    path = tmp_path / "h.csv"
    path.write_text("angle,range_cm,quality\n0,1,1\n")
    with pytest.raises(InputFormatError, match=r"h\.csv:1: unknown column 'range_cm'"):
        read_rplidar_csv(path)
    empty = tmp_path / "e.csv"
    empty.write_text("angle_deg,distance_mm,quality\n")
    with pytest.raises(InputFormatError, match="no data rows"):
        read_rplidar_csv(empty)
    wide = tmp_path / "w.csv"
    wide.write_text("1,2,3,4,5\n")
    with pytest.raises(InputFormatError, match=r"w\.csv:1: 5 columns"):
        read_rplidar_csv(wide)


def test_rplidar_folder(tmp_path: Path) -> None:
    folder = tmp_path / "scans"
    folder.mkdir()
    for i, name in enumerate(["b.csv", "a.csv", "c.csv"]):
        (folder / name).write_text(f"0,{1000 * (i + 1)},10\n90,{1000 * (i + 1)},10\n")
    (folder / "notes.txt").write_text("not a scan")
    log = read_rplidar_folder(folder)
    assert len(log) == 3
    np.testing.assert_allclose([s.ranges[0] for s in log.scans], [2.0, 1.0, 3.0])  # a, b, c
    assert [s.timestamp for s in log.scans] == [0.0, 1.0, 2.0]
    assert [s.index for s in log.scans] == [0, 1, 2]
    assert log.path == folder
    with pytest.raises(InputFormatError, match="no \\*.csv files"):
        read_rplidar_folder(tmp_path / "scans" / "..")
    (folder / "d.csv").write_text("0,1,1,0\n0,1,1,1\n")
    with pytest.raises(InputFormatError, match=r"d\.csv: holds 2 scans"):
        read_rplidar_folder(folder)


# ---------------------------------------------------------------------------------------------
# dispatch


def test_read_scan_log_dispatch(tmp_path: Path) -> None:
    csv = tmp_path / "one.CSV"
    csv.write_text("0,1000,1\n")
    folder = tmp_path / "dir"
    folder.mkdir()
    (folder / "x.csv").write_text("0,1000,1\n")
    carmen = write_log(tmp_path / "c.gz", [flaser([1.0] * 181)], gz=True)
    assert read_scan_log(csv).scans[0].max_range_m == 12.0
    assert read_scan_log(folder).path == folder
    assert len(read_scan_log(carmen).scans[0]) == 181
    bad = write_log(tmp_path / "bad.log", ["FLASER 2 1", flaser([1.0] * 180)])
    assert read_scan_log(bad, lenient=True).n_malformed_lines == 1


# ---------------------------------------------------------------------------------------------
# relations


def test_relations_round_trip(tmp_path: Path) -> None:
    path = tmp_path / "r.relations"
    path.write_text(
        "976052905.167303 976052911.885496 -0.056990 -0.128430 0.000000 0.000000 0.000000"
        " -1.682210\n"
        "\n"
        "976052896.784509 976052905.167303 -0.153130 -0.051420 0.1 0.2 0.3 -2.405850\n"
    )
    rel = read_relations(path)
    assert len(rel) == 2
    np.testing.assert_allclose(rel.t1, [976052905.167303, 976052896.784509], rtol=0, atol=1e-7)
    np.testing.assert_allclose(
        rel.delta, [[-0.05699, -0.12843, -1.68221], [-0.15313, -0.05142, -2.40585]]
    )
    out = tmp_path / "sub" / "copy.relations"
    write_relations(out, rel)
    back = read_relations(out)
    np.testing.assert_array_equal(back.t1, rel.t1)
    np.testing.assert_array_equal(back.t2, rel.t2)
    np.testing.assert_array_equal(back.delta, rel.delta)
    assert [p.name for p in out.parent.iterdir()] == ["copy.relations"]  # no temporary left behind


def test_relations_generated_round_trip(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    rel = Relations(
        t1=rng.uniform(1e9, 2e9, 50), t2=rng.uniform(1e9, 2e9, 50), delta=rng.normal(size=(50, 3))
    )
    write_relations(tmp_path / "g.relations", rel)
    back = read_relations(tmp_path / "g.relations")
    np.testing.assert_array_equal(back.delta, rel.delta)
    np.testing.assert_array_equal(back.t2, rel.t2)


@pytest.mark.parametrize(
    ("text", "line", "reason"),
    [
        ("1 2 3 4 5 6 7 8\n1 2 3 4 5 6 7\n", 2, "7 fields, expected 8"),
        ("1 2 3 4 5 6 7 8\n\n1 2 3 x 5 6 7 8\n", 3, "non-numeric"),
        ("1 2 nan 4 5 6 7 8\n", 1, "NaN or infinite"),
    ],
)
def test_relations_malformed(tmp_path: Path, text: str, line: int, reason: str) -> None:
    path = tmp_path / "bad.relations"
    path.write_text(text)
    with pytest.raises(InputFormatError, match=rf"bad\.relations:{line}: {reason}"):
        read_relations(path)


def test_relations_empty_and_missing(tmp_path: Path) -> None:
    path = tmp_path / "empty.relations"
    path.write_text("# nothing\n\n")
    with pytest.raises(InputFormatError, match="no relations"):
        read_relations(path)
    with pytest.raises(InputFormatError, match="file not found"):
        read_relations(tmp_path / "missing.relations")


# ---------------------------------------------------------------------------------------------
# real data (skipped without the shared data folder)


def _shared(*parts: str) -> Path:
    path = data_path(*parts)
    if path is None:
        pytest.skip(NO_DATA)
    return path


@pytest.mark.data
def test_real_intel_log() -> None:
    log = read_carmen(_shared("carmen", "intel-corrected.log.gz"))
    assert len(log) == 910
    assert {len(scan) for scan in log.scans} == {180}
    assert log.n_malformed_lines == 0 and log.n_invalid_beams == 0
    first = log.scans[0]
    assert first.angles[0] == pytest.approx(-math.pi / 2)
    assert first.angles[1] - first.angles[0] == pytest.approx(math.pi / 180)
    assert first.timestamp == pytest.approx(32.9068)
    np.testing.assert_allclose(first.logged_pose, [0.600266, -0.0320327, -0.354665])
    all_ranges = np.concatenate([scan.ranges for scan in log.scans])
    assert 0.2 < all_ranges.min() and all_ranges.max() == pytest.approx(81.83)
    traj = log.logged_trajectory()
    assert traj is not None and len(traj) == 910
    # intel's timestamps go back four times, so the trajectory is indexed by scan number
    np.testing.assert_array_equal(traj.timestamps, np.arange(910.0))
    assert 400.0 < traj.path_length_m < 600.0


@pytest.mark.data
def test_real_carmen_logs_all_read() -> None:
    folder = _shared("carmen")
    files = sorted(folder.glob("*.gz"))
    assert len(files) >= 8
    for path in files:
        log = read_scan_log(path)
        assert len(log) > 200, path.name
        assert log.n_malformed_lines == 0
        widths = {len(scan) for scan in log.scans}
        assert len(widths) == 1 and widths <= {180, 181, 360, 361}, (path.name, widths)
        n = widths.pop()
        step = math.pi / (n - 1) if n % 2 else math.pi / n
        np.testing.assert_allclose(np.diff(log.scans[0].angles), step)
        assert np.all(np.isfinite(np.concatenate([s.ranges for s in log.scans])))
        assert log.logged_trajectory() is not None


@pytest.mark.data
def test_real_fr079_uses_param_max_range() -> None:
    path = data_path("carmen", "freiburg-079-corrected.log.gz")
    if path is None:
        pytest.skip(NO_DATA)
    log = read_carmen(path)
    assert len(log) == 4791 and len(log.scans[0]) == 360
    assert log.scans[0].max_range_m == pytest.approx(80.99)


@pytest.mark.data
def test_real_intel_relations() -> None:
    path = _shared("relations", "intel.relations")
    rows = [line.split() for line in path.read_text().splitlines() if line.strip()]
    assert rows and all(len(row) == 8 for row in rows)
    rel = read_relations(path)
    assert len(rel) == len(rows) > 0
    assert rel.delta.shape == (len(rows), 3)
    assert rel.t1[0] == pytest.approx(976052905.167303)
    np.testing.assert_allclose(rel.delta[0], [-0.05699, -0.12843, -1.68221])
    assert np.all(np.abs(rel.delta[:, 2]) <= math.pi + 1e-6)


def test_carmen_logs_selects_by_stem(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from adaptive_slam.paths import carmen_logs

    monkeypatch.setenv("ADAPTIVE_SLAM_DATA", str(tmp_path))
    assert carmen_logs() is None  # no carmen/ folder
    (tmp_path / "carmen").mkdir()
    for stem in ("intel", "aces", "freiburg-079"):
        (tmp_path / "carmen" / f"{stem}-corrected.log.gz").write_bytes(b"")
    (tmp_path / "carmen" / "LICENSE.txt").write_text("not a log")
    names = [p.name for p in carmen_logs() or []]
    assert names == [
        "aces-corrected.log.gz",
        "freiburg-079-corrected.log.gz",
        "intel-corrected.log.gz",
    ]
    chosen = carmen_logs("intel,freiburg-079,unknown") or []
    assert [p.name for p in chosen] == ["freiburg-079-corrected.log.gz", "intel-corrected.log.gz"]
