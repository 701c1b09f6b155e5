"""``adaptive-slam slam2d --localize-on DIR``: tracking a log on the map an earlier run saved
(``adaptive_slam.slam2d.localize_map``). The map is a ``sim:room`` mapping run; the localized
log is another drive through the same room (other sensor and odometry noise), started part-way
round, from an initial pose that is off by 0.25 m and 6°."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from adaptive_slam.cli import main
from adaptive_slam.datasets import ScanLog
from adaptive_slam.geometry import se2
from adaptive_slam.sim import SimulatedRun, make_room, simulate_run
from adaptive_slam.slam2d.config import Slam2DConfig
from adaptive_slam.slam2d.localize_map import read_saved_map, run_localization

SKIP = 25  # the localized drive starts this many scans into the route
#: the SLAM's defaults with the simulated odometry predicting each scan
ODOMETRY = replace(Slam2DConfig(), tracking=replace(Slam2DConfig().tracking, use_odometry=True))


def second_drive() -> tuple[SimulatedRun, np.ndarray]:
    """The drive to localize (``sim:room`` with seed 3: same room, other noise) and its true
    poses in the map's frame (the first scan of the run ``map_dir`` was made from, seed 0)."""
    mapping = simulate_run(make_room(0), seed=0)
    drive = simulate_run(make_room(0), seed=3)
    to_map = se2.inverse(mapping.ground_truth.poses[0])
    truth = se2.compose_many(np.repeat(to_map[None], len(drive), 0), drive.ground_truth.poses)
    return drive, truth


@pytest.fixture(scope="module")
def map_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("map") / "room"
    assert main(["slam2d", "--log", "sim:room", "--out", str(out), "--no-progress"]) == 0
    return out


def files(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in folder.iterdir() if p.is_file()}


@pytest.mark.parametrize("local_slam", [True, False])
def test_a_second_drive_is_tracked_in_the_map_frame_from_a_wrong_start(
    map_dir: Path, local_slam: bool
) -> None:
    """Both localizers: the local SLAM anchored to the map (the default) and the scan-by-scan
    ICP on the map."""
    drive, truth = second_drive()
    log = ScanLog(drive.scans[SKIP:], Path("sim:room seed 3"))
    start = se2.compose(truth[SKIP], np.array([0.25, -0.2, 0.1]))  # 0.32 m, 5.7° off
    before = files(map_dir)
    trajectory, metrics, _ = run_localization(
        log, read_saved_map(map_dir), ODOMETRY, start, local_slam=local_slam
    )
    assert files(map_dir) == before  # the saved map is only read
    assert len(trajectory) == len(log) == metrics["n_scans"]
    err = se2.between_many(truth[SKIP:], trajectory.poses)
    # in the map frame, no alignment: measured 5.3 mm / 0.10° worst
    assert np.hypot(err[:, 0], err[:, 1]).max() < 0.03
    assert np.degrees(np.abs(err[:, 2])).max() < 0.5
    assert metrics["localization_correlative_used"] >= 1  # the first scan's search fixed the start
    assert metrics["localization_inlier_ratio_min"] > 0.9
    assert "n_keyframes" not in metrics and metrics["mode"] == "localize"
    assert metrics["localization_local_slam"] is local_slam
    if local_slam:  # the whole room is mapped: every keyframe matches the map and is anchored
        assert metrics["localization_anchors"] == metrics["localization_keyframes_in_memory"] > 5
        assert metrics["localization_anchors_rejected"] == 0


def test_without_the_search_the_wrong_start_would_stay(map_dir: Path) -> None:
    """The same start with ICP alone (a zero correlative window) does not recover: the search
    is what the first scan needs."""
    drive, truth = second_drive()
    truth0 = truth[SKIP]
    start = se2.compose(truth0, np.array([0.0, 0.0, 0.6]))  # 34°: beyond ICP's basin
    base = Slam2DConfig()
    log = ScanLog(drive.scans[SKIP : SKIP + 5], Path("sim"))
    tracking = replace(base.tracking, use_odometry=True)
    found, _, _ = run_localization(
        log, read_saved_map(map_dir), replace(base, tracking=tracking), start
    )
    assert np.hypot(*se2.between(truth0, found.poses[0])[:2]) < 0.05
    narrow = replace(tracking, correlative=replace(tracking.correlative, window_theta_rad=0.02))
    lost, _, _ = run_localization(
        log, read_saved_map(map_dir), replace(base, tracking=narrow), start
    )
    assert abs(se2.between(truth0, lost.poses[0])[2]) > 0.3


def test_cli_localize_on_writes_trajectory_metrics_and_groundtruth(
    map_dir: Path, tmp_path: Path
) -> None:
    from adaptive_slam.atomic import MANIFEST

    out = tmp_path / "loc"
    argv = ["slam2d", "--log", "sim:room", "--localize-on", str(map_dir), "--out", str(out)]
    assert main([*argv, "--reference", "log", "--no-progress", "--use-odometry"]) == 0
    names = sorted(p.name for p in out.iterdir() if p.name != MANIFEST)
    assert names == ["groundtruth.tum", "metrics.json", "trajectory.tum", "trajectory_online.tum"]
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["map"] == str(map_dir) and metrics["n_scans"] == 103
    assert metrics["ate_rmse_m"] < 0.02  # measured 0.002 m
    assert metrics["online_ate_rmse_m"] < 0.02
    assert metrics["localization_local_slam"] is True
    old = tmp_path / "old"  # the scan-by-scan localizer writes its online poses only
    argv[-1] = str(old)
    assert main([*argv, "--no-progress", "--use-odometry", "localization.local_slam=false"]) == 0
    assert not (old / "trajectory_online.tum").exists()
    assert json.loads((old / "metrics.json").read_text())["localization_local_slam"] is False
    assert metrics["use_odometry"] is True


def one_line(capsys: pytest.CaptureFixture[str]) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    return err[0]


def test_a_folder_without_a_map_is_one_line_before_any_work(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    def refuse(*_: object, **__: object) -> None:
        raise AssertionError("the log was read before the map was checked")

    monkeypatch.setattr("adaptive_slam.cli.load_log", refuse)
    empty = tmp_path / "empty"
    empty.mkdir()
    out = tmp_path / "out"
    argv = ["slam2d", "--log", "sim:room", "--localize-on", str(empty), "--out", str(out)]
    assert main([*argv, "--no-progress"]) == 2
    assert str(empty / "map.npy") in one_line(capsys)
    assert not out.exists()
    (empty / "map.npy").write_bytes(b"not numpy")
    assert main([*argv, "--no-progress"]) == 2
    assert str(empty / "map.npy") in one_line(capsys)
    np.save(empty / "map.npy", np.zeros((5, 3)))
    assert main([*argv, "--no-progress"]) == 2
    assert "expected N x 2 map points" in one_line(capsys)


def test_out_must_not_be_the_map_folder(map_dir: Path, capsys: pytest.CaptureFixture[str]) -> None:
    before = files(map_dir)
    argv = ["slam2d", "--log", "sim:room", "--localize-on", str(map_dir), "--out", str(map_dir)]
    assert main([*argv, "--no-progress"]) == 2
    assert "must differ from --localize-on" in one_line(capsys)
    assert files(map_dir) == before


@pytest.mark.parametrize("local_slam", [True, False])
def test_kidnapped_start_is_found_by_the_global_search(map_dir: Path, local_slam: bool) -> None:
    drive, truth = second_drive()
    start = SKIP + 30  # across the room from the mapping run's start
    log = ScanLog(drive.scans[start : start + 10], Path("sim"))
    config = ODOMETRY
    unknown = np.array([0.0, 0.0, 0.0])
    assert np.hypot(*se2.between(unknown, truth[start])[:2]) > 2.0  # far beyond the window
    points = read_saved_map(map_dir)
    found, metrics, _ = run_localization(
        log, points, config, unknown, global_search=True, local_slam=local_slam
    )
    err = se2.between_many(truth[start : start + 10], found.poses)
    assert np.hypot(err[:, 0], err[:, 1]).max() < 0.03  # measured 4 mm
    assert metrics["localization_global_search"] is True
    lost, _, _ = run_localization(log, points, config, unknown, local_slam=local_slam)
    assert np.hypot(*se2.between(truth[start], lost.poses[0])[:2]) > 0.5


def test_a_scan_that_sees_mostly_what_the_map_lacks_keeps_its_odometry_prediction(
    map_dir: Path,
) -> None:
    from adaptive_slam.datasets import LaserScan
    from adaptive_slam.slam2d.localize_map import MapLocalizer

    drive, truth = second_drive()
    first, second = drive.scans[SKIP], drive.scans[SKIP + 1]
    angles = np.linspace(-np.pi, np.pi, 360, endpoint=False)
    ring = LaserScan(np.full(360, 0.7), angles, second.timestamp, odometry=second.odometry)
    config = ODOMETRY
    start = truth[SKIP]
    poses = {}
    for floor in (0.5, 0.0):
        loc = MapLocalizer(read_saved_map(map_dir), config, start, min_inlier_ratio=floor)
        a = loc.step(first)
        b = loc.step(ring)  # a 0.7 m ring: nothing of the room
        assert a is not None and b is not None and b.inlier_ratio < 0.5
        poses[floor] = (a.pose, b.pose, loc.counters["n_prediction_kept"])
    pose_a, pose_b, kept = poses[0.5]
    prediction = se2.compose(pose_a, se2.between(first.odometry, second.odometry))
    np.testing.assert_allclose(pose_b, prediction, atol=1e-12)
    assert kept == 1
    assert poses[0.0][2] == 0 and np.hypot(*(poses[0.0][1] - prediction)[:2]) > 0.01


def test_recent_scans_join_the_target_and_never_the_saved_map(map_dir: Path) -> None:
    """``recent_scans`` = N: ICP's target is the saved map plus the last N localized scans in
    the map frame (a ring buffer); the saved map itself is never changed; N = 0 is the map
    alone."""
    from adaptive_slam.slam2d.filters import scan_to_points
    from adaptive_slam.slam2d.localize_map import MapLocalizer

    drive, truth = second_drive()
    start = truth[SKIP]
    config = ODOMETRY
    points = read_saved_map(map_dir)
    loc = MapLocalizer(points.copy(), config, start, recent_scans=3)
    sizes, poses = [], []
    for scan in drive.scans[SKIP : SKIP + 5]:
        result = loc.step(scan)
        assert result is not None
        poses.append(result.pose)
        sizes.append(len(scan_to_points(scan, config.scan_filter)[0]))
    np.testing.assert_array_equal(loc.map_points, points)
    assert loc._with_recent is not None
    # the map and the last three scans, each where it was localized
    assert len(loc._with_recent.points) == len(points) + sum(sizes[-3:])
    last = se2.transform_points(
        poses[-1], scan_to_points(drive.scans[SKIP + 4], config.scan_filter)[0]
    )
    np.testing.assert_allclose(loc._with_recent.points[-len(last) :], last)
    alone = MapLocalizer(points, config, start, recent_scans=0)
    for scan in drive.scans[SKIP : SKIP + 5]:
        alone.step(scan)
    assert alone._with_recent is None


@pytest.mark.parametrize(
    "override",
    [
        "localization.recent_scans=-1",
        "localization.anchor_sigma_xy_m=0",
        "localization.anchor_sigma_theta_rad=-0.1",
    ],
)
def test_bad_localization_settings_are_one_line_before_any_work(
    map_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], override: str
) -> None:
    argv = [
        "slam2d",
        "--log",
        "sim:room",
        "--localize-on",
        str(map_dir),
        "--out",
        str(tmp_path / "x"),
    ]
    assert main([*argv, "--no-progress", override]) == 2
    assert override.split("=")[0] in one_line(capsys)
    assert not (tmp_path / "x").exists()


def test_local_slam_anchor_pulls_the_keyframe_onto_the_map_and_skips_what_it_lacks(
    map_dir: Path,
) -> None:
    """The anchor of a keyframe is its scan's ICP match on the saved map: a keyframe tracked
    0.15 m off (and tied there by a 0.05 m odometry edge) is pulled back towards where the scan
    fits the map — most of the way with anchors as tight as that edge, less with the default
    loose ones; a scan that sees nothing of the map (a 0.7 m ring) adds no prior and is
    counted."""
    from adaptive_slam.datasets import LaserScan
    from adaptive_slam.slam2d.filters import scan_to_points
    from adaptive_slam.slam2d.localize_map import AnchoredLocalizer

    drive, truth = second_drive()
    config = ODOMETRY
    left = {}
    for sigmas in ((0.05, 0.01), None):
        kwargs = {} if sigmas is None else {"anchor_sigmas": sigmas}
        loc = AnchoredLocalizer(read_saved_map(map_dir), config, truth[SKIP], **kwargs)
        first = loc.step(drive.scans[SKIP])
        assert first is not None and loc.slam is not None
        assert loc.counters["n_anchors"] == 1
        # a second keyframe, committed 0.15 m off, then anchored
        points, _ = scan_to_points(drive.scans[SKIP], config.scan_filter)
        off = se2.compose(first.pose, np.array([0.15, 0.0, 0.0]))
        graph = loc.slam.graph
        graph.add_node(off, se2.between(graph.poses[0], off))
        loc._anchor(1, points, off)
        poses = graph.optimize(extra_iterations=2)
        assert loc.counters["n_anchors"] == 2
        left[sigmas is None] = float(np.hypot(*(poses[1] - first.pose)[:2]))
    assert left[False] < 0.08  # tight anchors: pulled most of the way back
    assert left[False] < left[True] < 0.15  # the default's: part of the way
    angles = np.linspace(-np.pi, np.pi, 360, endpoint=False)
    ring = LaserScan(np.full(360, 0.7), angles, 0.0)
    ring_points, _ = scan_to_points(ring, config.scan_filter)
    loc._anchor(1, ring_points, poses[1])
    assert loc.counters["n_anchors"] == 2 and loc.counters["n_anchors_rejected"] == 1


def test_final_and_online_trajectories_share_the_logs_time_base(map_dir: Path) -> None:
    """A log whose timestamps go backwards (Intel's raw log has 631 such scans) is put on the
    scan-index clock, as the SLAM's own trajectory is: the final (local-SLAM) trajectory too,
    not the scans' raw timestamps."""
    drive, truth = second_drive()
    scans = list(drive.scans[SKIP : SKIP + 20])
    scans[5] = replace(scans[5], timestamp=scans[3].timestamp)  # backwards
    log = ScanLog(scans, Path("sim"))
    final, _, online = run_localization(log, read_saved_map(map_dir), ODOMETRY, truth[SKIP])
    indices = np.array([s.index for s in scans], dtype=float)
    np.testing.assert_array_equal(online.timestamps, indices)
    np.testing.assert_array_equal(final.timestamps, indices)
    assert final is not online and len(final) == len(online) == 20
