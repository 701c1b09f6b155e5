"""A CARMEN log's wheel odometry: the ODOM stream interpolated at each scan's own timestamp, and
timestamps out of order counted, never reordered."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from adaptive_slam.datasets import read_scan_log
from adaptive_slam.errors import InputFormatError


def _odom(x: float, y: float, th: float, t: float) -> str:
    return f"ODOM {x} {y} {th} 0.1 0.0 0.0 {t} host {t}"


def _flaser(t: float, odom: tuple[float, float, float]) -> str:
    ranges = " ".join(["2.0"] * 180)
    x, y, th = odom
    return f"FLASER 180 {ranges} {x} {y} {th} {x} {y} {th} {t} host {t}"


def _write(path: Path, lines: list[str]) -> Path:
    path.write_text("\n".join(lines) + "\n")
    return path


def test_each_scan_gets_the_odometry_stream_at_its_own_timestamp(tmp_path: Path) -> None:
    # readings at t = 0, 1, 2 (x = 0, 1, 3; heading across ±π); the laser lines carry the last
    # reading before them, as CARMEN logs do
    log = _write(
        tmp_path / "a.log",
        [
            _odom(0.0, 0.0, 3.0, 0.0),
            _flaser(0.25, (0.0, 0.0, 3.0)),
            _odom(1.0, 0.0, -3.0, 1.0),
            _flaser(1.5, (1.0, 0.0, -3.0)),
            _odom(3.0, 2.0, -3.0, 2.0),
        ],
    )
    scans = read_scan_log(log)
    # scan 0: a quarter of the way from reading 0 to reading 1, heading the short way over π
    dth = math.remainder(-3.0 - 3.0, 2 * math.pi)
    expected = math.remainder(3.0 + 0.25 * dth, 2 * math.pi)
    np.testing.assert_allclose(scans[0].odometry, [0.25, 0.0, expected], atol=1e-12)
    np.testing.assert_allclose(scans[1].odometry, [2.0, 1.0, -3.0], atol=1e-12)
    assert scans.n_odometry_readings == 3 and scans.n_odometry_interpolated == 2
    assert scans.n_scans_out_of_order == 0 and scans.n_odometry_out_of_order == 0
    # the laser lines' own fields, one flag away
    logged = read_scan_log(log, interpolate_odometry=False)
    np.testing.assert_allclose(logged[0].odometry, [0.0, 0.0, 3.0])
    np.testing.assert_allclose(logged[1].odometry, [1.0, 0.0, -3.0])
    assert logged.n_odometry_interpolated == 0


def test_out_of_order_timestamps_are_counted_and_the_file_order_kept(tmp_path: Path) -> None:
    # scan 1 is stamped late (after the reading that follows it) and scan 2 earlier than scan 1;
    # reading 3 is stamped earlier than reading 2: nothing is reordered, the two scans whose
    # stamps do not lie between their neighbouring readings keep their lines' own odometry
    log = _write(
        tmp_path / "b.log",
        [
            _odom(0.0, 0.0, 0.0, 0.0),
            _flaser(0.5, (0.0, 0.0, 0.0)),
            _odom(1.0, 0.0, 0.0, 1.0),
            _flaser(2.7, (1.0, 0.0, 0.0)),  # late: the next reading is stamped 2.0
            _odom(2.0, 0.0, 0.0, 2.0),
            _flaser(2.2, (2.0, 0.0, 0.0)),  # earlier than the scan before it
            _odom(3.0, 0.0, 0.0, 1.9),  # earlier than the reading before it
            _flaser(3.5, (3.0, 0.0, 0.0)),  # after the last reading: nothing to interpolate
        ],
    )
    scans = read_scan_log(log)
    assert [s.index for s in scans] == [0, 1, 2, 3]
    assert [s.timestamp for s in scans] == [0.5, 2.7, 2.2, 3.5]  # as logged, in file order
    assert scans.n_scans_out_of_order == 1
    assert scans.n_odometry_out_of_order == 1
    assert scans.n_odometry_interpolated == 1
    np.testing.assert_allclose(scans[0].odometry, [0.5, 0.0, 0.0])
    np.testing.assert_allclose(scans[1].odometry, [1.0, 0.0, 0.0])  # its own line's
    np.testing.assert_allclose(scans[2].odometry, [2.0, 0.0, 0.0])  # between 2.0 and 1.9: its own
    np.testing.assert_allclose(scans[3].odometry, [3.0, 0.0, 0.0])


def test_a_malformed_odom_line_names_its_line(tmp_path: Path) -> None:
    log = _write(
        tmp_path / "c.log", [_odom(0.0, 0.0, 0.0, 0.0), "ODOM 1.0 zero", _flaser(0.5, (0, 0, 0))]
    )
    with pytest.raises(InputFormatError, match=r"c\.log:2.*malformed ODOM line"):
        read_scan_log(log)
    lenient = read_scan_log(log, lenient=True)
    assert lenient.n_malformed_lines == 1 and len(lenient) == 1


@pytest.mark.skipif(
    not Path(__file__).parents[1].joinpath("../shared/data/raw2d/intel.clf.gz").exists(),
    reason="shared data not found (../shared/data/raw2d)",
)
def test_intel_raw_log_counts() -> None:
    log = read_scan_log(Path(__file__).parents[1] / "../shared/data/raw2d/intel.clf.gz")
    # the data README: 13,631 scans, 26,915 ODOM lines, 631 scans out of time order
    assert len(log) == 13631 and log.n_odometry_readings == 26915
    assert log.n_scans_out_of_order == 631
    assert 0 < log.n_odometry_interpolated < len(log)


def test_odometry_is_on_by_default_exactly_when_the_log_carries_some() -> None:
    from dataclasses import replace

    from adaptive_slam.datasets import ScanLog
    from adaptive_slam.datasets.scan import LaserScan
    from adaptive_slam.slam2d.config import Slam2DConfig
    from adaptive_slam.slam2d.run import resolve_odometry

    beams = np.linspace(-1.0, 1.0, 20)
    with_odom = ScanLog([LaserScan(np.ones(20), beams, odometry=np.zeros(3))], Path("a"))
    without = ScanLog([LaserScan(np.ones(20), beams)], Path("b"))
    auto = Slam2DConfig()
    assert auto.tracking.use_odometry is None  # conf/slam2d.yaml: null
    assert resolve_odometry(auto, with_odom).tracking.use_odometry is True
    assert resolve_odometry(auto, without).tracking.use_odometry is False
    off = replace(auto, tracking=replace(auto.tracking, use_odometry=False))  # --no-odometry
    assert resolve_odometry(off, with_odom).tracking.use_odometry is False


def test_the_wheel_noise_grows_with_the_motion_and_a_slip_drops_the_edge() -> None:
    from dataclasses import replace

    from adaptive_slam.datasets.scan import LaserScan
    from adaptive_slam.slam2d.config import Slam2DConfig
    from adaptive_slam.slam2d.keyframes import Keyframe
    from adaptive_slam.slam2d.slam import Slam2D

    base = Slam2DConfig()
    pg = base.pose_graph
    still = pg.wheel_sigmas(np.zeros(3))
    drive = pg.wheel_sigmas(np.array([1.0, 0.0, 0.0]))
    turn = pg.wheel_sigmas(np.array([0.0, 0.0, 1.0]))
    np.testing.assert_allclose(still, [0.01, 0.01, 0.005])
    np.testing.assert_allclose(drive, [0.06, 0.06, 0.025])
    np.testing.assert_allclose(turn, [0.01, 0.01, 0.105])
    config = replace(
        base,
        tracking=replace(base.tracking, use_odometry=True),
        pose_graph=replace(pg, wheel_factors=True),
    )
    slam = Slam2D(config)
    previous = Keyframe(np.zeros((3, 2)), 0, 0.0, odometry=np.zeros(3))
    scan = LaserScan(np.ones(3), np.zeros(3), odometry=np.array([1.0, 0.0, 0.0]))
    # the matched motion agrees with the wheels: an edge with the wheels' motion
    agree = slam._wheel_motion(previous, scan, np.array([1.02, 0.0, 0.0]))
    np.testing.assert_allclose(agree, [1.0, 0.0, 0.0])  # type: ignore[arg-type]
    # 0.5 m off (over 8 sigmas at 1 m of motion): the wheels slipped, no edge, counted
    assert slam._wheel_motion(previous, scan, np.array([0.5, 0.0, 0.0])) is None
    assert slam.counters["n_wheel_slips"] == 1 and slam.counters["n_wheel_edges"] == 1
    # off by default
    assert Slam2D(replace(config, pose_graph=pg))._wheel_motion(previous, scan, agree) is None


def _corridor(dead_end: bool) -> np.ndarray:
    """Two walls 2 m apart along x with door jambs every metre; with ``dead_end`` the corridor
    ends in a wall at x = 2 m."""
    xs = np.arange(-6.0, 2.0 if dead_end else 6.0, 0.05)
    walls = np.vstack([np.c_[xs, np.ones_like(xs)], np.c_[xs, -np.ones_like(xs)]])
    ys = np.arange(1.0, 1.5, 0.05)
    jambs = [
        np.c_[np.full_like(ys, c + s), ys] for c in np.arange(-5.5, xs[-1]) for s in (-0.2, 0.2)
    ]
    end = [np.c_[np.full(40, 2.0), np.linspace(-1.0, 1.0, 40)]] if dead_end else []
    return np.vstack([walls, *jambs, *end])


def _verify_closure(points: np.ndarray, ambiguity: float | None) -> tuple[bool, int]:
    """A loop from keyframe 2 onto keyframe 0 (the same place, estimated 0.3 m ahead)."""
    from dataclasses import replace

    from adaptive_slam.datasets.scan import LaserScan
    from adaptive_slam.slam2d.config import Slam2DConfig
    from adaptive_slam.slam2d.keyframes import KeyframeMap
    from adaptive_slam.slam2d.loop_closure import LoopCloser
    from adaptive_slam.slam2d.pose_graph import PoseGraph2D

    base = Slam2DConfig()
    lc = replace(
        base.loop_closure,
        min_separation_keyframes=1,
        submap_half_width=0,
        max_correction_m=5.0,
        ambiguity_ratio=ambiguity,
    )
    config = replace(base, loop_closure=lc)
    kmap = KeyframeMap(config, PoseGraph2D(config.pose_graph))
    scan = LaserScan(np.ones(3), np.zeros(3))
    for k, pose in enumerate(([0.0, 0.0, 0.0], [0.5, 0.0, 0.0], [0.3, 0.0, 0.0])):
        prev = kmap.graph.poses[-1] if kmap.keyframes else None
        odom = None if prev is None else np.asarray(pose) - prev
        # keyframe 0 (the candidate) mapped the whole corridor, keyframe 2 sees 3 m either way
        seen = points if k == 0 else points[np.abs(points[:, 0]) < 3.0]
        kmap.add(seen, scan, np.asarray(pose), odom, None)
    counters = {"n_loop_attempts": 0, "n_loop_rejected": 0, "n_loop_ambiguous": 0}
    closer = LoopCloser(config, kmap, counters)
    relative = closer.verify(0, 2, kmap.keyframes[2].points)
    return relative is not None, counters["n_loop_ambiguous"]


def test_a_closure_in_a_corridor_of_look_alike_bays_is_rejected_as_ambiguous() -> None:
    # jambs every metre: the correlative search fits a metre ahead and behind as well as in
    # place; with ambiguity_ratio the closure is rejected, without it accepted
    periodic = _corridor(dead_end=False)
    assert _verify_closure(periodic, None) == (True, 0)
    assert _verify_closure(periodic, 0.9) == (False, 1)
    # the corridor's end wall makes the place unique: accepted with the test on
    assert _verify_closure(_corridor(dead_end=True), 0.9) == (True, 0)
