"""Tests of the simulated 2D world, the RPLIDAR-A1-like sensor and the simulated runs."""

from __future__ import annotations

import pickle

import numpy as np
import pytest

from adaptive_slam.geometry import se2
from adaptive_slam.sim import (
    AB_DISPLACEMENT,
    OdometryNoise,
    RPLidarA1Model,
    World2D,
    box_segments,
    make_room,
    make_room_and_hallway,
    simulate_ab_pair,
    simulate_run,
)


def _exact_sensor() -> RPLidarA1Model:
    """A noise-free, dropout-free sensor."""
    return RPLidarA1Model(range_noise_sigma_m=0.0, dropout_prob=0.0)


@pytest.fixture(scope="module")
def square() -> World2D:
    return World2D(box_segments(0.0, 0.0, 4.0, 4.0), name="square")


def test_world_bounds_and_pickle(square: World2D) -> None:
    assert square.bounds() == (0.0, 0.0, 4.0, 4.0)
    assert make_room(0).bounds() == pytest.approx((0.0, 0.0, 6.0, 5.0))
    xmin, ymin, xmax, ymax = make_room_and_hallway(0).bounds()
    assert (xmin, ymin) == pytest.approx((-2.5, -2.5))
    assert (xmax, ymax) == pytest.approx((12.5, 8.5))
    square.cast(np.zeros(2) + 1.0, np.array([[1.0, 0.0]]))  # builds the cached scene
    clone = pickle.loads(pickle.dumps(square))
    t_hit, seg = clone.cast(np.array([1.0, 1.0]), np.array([[1.0, 0.0]]))
    assert t_hit[0] == pytest.approx(3.0, abs=1e-5)
    assert seg[0] == 1  # the x = 4 wall is the second segment


def test_scene_is_cached(square: World2D) -> None:
    assert square.scene is square.scene


def test_range_accuracy_axis_aligned_square(square: World2D) -> None:
    sensor = _exact_sensor()
    scan = sensor.scan(square, [1.0, 1.5, 0.0], np.random.default_rng(0))
    assert len(scan) == 360
    np.testing.assert_allclose(scan.angles[[0, 90, 180, 270]], np.deg2rad([0, 90, 180, 270]))
    assert scan.ranges[0] == pytest.approx(3.0, abs=1e-4)
    assert scan.ranges[90] == pytest.approx(2.5, abs=1e-4)
    assert scan.ranges[180] == pytest.approx(1.0, abs=1e-4)
    assert scan.ranges[270] == pytest.approx(1.5, abs=1e-4)
    # Beam 45° from (1, 1.5) hits the wall y = 4 at distance 2.5·√2.
    assert scan.ranges[45] == pytest.approx(2.5 * np.sqrt(2.0), abs=1e-4)
    # Rotating the sensor by 90° rotates what each beam sees.
    rotated = sensor.scan(square, [1.0, 1.5, np.pi / 2], np.random.default_rng(0))
    assert rotated.ranges[0] == pytest.approx(2.5, abs=1e-4)
    assert rotated.ranges[90] == pytest.approx(1.0, abs=1e-4)
    assert rotated.ranges[180] == pytest.approx(1.5, abs=1e-4)
    assert scan.logged_pose is not None
    np.testing.assert_allclose(scan.logged_pose, np.array([1.0, 1.5, 0.0]))
    assert scan.max_range_m == 12.0


def test_every_beam_matches_geometry(square: World2D) -> None:
    sensor = _exact_sensor()
    x, y = 1.3, 2.2
    scan = sensor.scan(square, [x, y, 0.0], np.random.default_rng(0))
    c, s = np.cos(scan.angles), np.sin(scan.angles)
    with np.errstate(divide="ignore"):
        tx = np.where(c > 0, (4.0 - x) / c, np.where(c < 0, -x / c, np.inf))
        ty = np.where(s > 0, (4.0 - y) / s, np.where(s < 0, -y / s, np.inf))
    expected = np.minimum(tx, ty)
    np.testing.assert_allclose(scan.ranges, expected, atol=1e-4)


def test_deterministic_same_seed() -> None:
    world = make_room_and_hallway(3)
    a = simulate_run(world, n_scans=20, seed=7)
    b = simulate_run(make_room_and_hallway(3), n_scans=20, seed=7)
    for sa, sb in zip(a.scans, b.scans, strict=True):
        np.testing.assert_array_equal(sa.ranges, sb.ranges)
        np.testing.assert_array_equal(sa.quality, sb.quality)
        np.testing.assert_array_equal(sa.odometry, sb.odometry)
    c = simulate_run(world, n_scans=20, seed=8)
    assert not np.array_equal(a.scans[5].ranges, c.scans[5].ranges)
    np.testing.assert_array_equal(make_room(5).segments, make_room(5).segments)
    assert not np.array_equal(make_room(5).segments, make_room(6).segments)
    pa, pb = simulate_ab_pair(2), simulate_ab_pair(2)
    np.testing.assert_array_equal(pa[0].ranges, pb[0].ranges)
    np.testing.assert_array_equal(pa[1].ranges, pb[1].ranges)


def test_noise_sigma_matches_configuration(square: World2D) -> None:
    sigma = 0.01
    sensor = RPLidarA1Model(range_noise_sigma_m=sigma, dropout_prob=0.0)
    exact = _exact_sensor().scan(square, [2.0, 2.0, 0.0], np.random.default_rng(0)).ranges
    rng = np.random.default_rng(1)
    residuals = []
    for _ in range(30):
        scan = sensor.scan(square, [2.0, 2.0, 0.0], rng)
        assert scan.quality is not None
        assert np.all(scan.quality >= sensor.low_quality_threshold)  # all near, high quality
        residuals.append(scan.ranges - exact)
    res = np.concatenate(residuals)
    assert len(res) == 30 * 360
    assert abs(float(np.mean(res))) < 0.0005
    assert float(np.std(res)) == pytest.approx(sigma, rel=0.05)

    proportional = RPLidarA1Model(range_noise_sigma_m=0.0, range_noise_per_m=0.01, dropout_prob=0.0)
    rel_res = np.concatenate(
        [
            (proportional.scan(square, [2.0, 2.0, 0.0], rng).ranges - exact) / exact
            for _ in range(30)
        ]
    )
    assert float(np.std(rel_res)) == pytest.approx(0.01, rel=0.05)


def test_low_quality_points_are_noisier() -> None:
    # A long narrow corridor: beams along it hit far walls at grazing incidence (low quality).
    world = World2D(box_segments(0.0, 0.0, 11.0, 1.0), name="corridor")
    sensor = RPLidarA1Model(range_noise_sigma_m=0.01, dropout_prob=0.0)
    exact_sensor = _exact_sensor()
    rng = np.random.default_rng(4)
    pose = [5.5, 0.5, 0.0]
    exact = exact_sensor.scan(world, pose, np.random.default_rng(0))
    low_res, high_res = [], []
    for _ in range(300):
        scan = sensor.scan(world, pose, rng)
        assert scan.quality is not None
        both = (scan.ranges > 0) & (exact.ranges > 0)
        low = both & (scan.quality < sensor.low_quality_threshold)
        high = both & (scan.quality >= sensor.low_quality_threshold)
        low_res.append((scan.ranges - exact.ranges)[low])
        high_res.append((scan.ranges - exact.ranges)[high])
        near_perpendicular = np.abs(np.sin(scan.angles)) > 0.99
        assert np.all(scan.quality[near_perpendicular & both] > 200)
    low_all, high_all = np.concatenate(low_res), np.concatenate(high_res)
    assert len(low_all) > 200 and len(high_all) > 1000
    assert float(np.std(high_all)) == pytest.approx(0.01, rel=0.1)
    assert float(np.std(low_all)) == pytest.approx(0.03, rel=0.15)


def test_max_range_and_no_return() -> None:
    sensor = RPLidarA1Model()
    rng = np.random.default_rng(0)
    # Square 30 m room: every wall is farther than 12 m from the centre → no returns at all.
    big = World2D(box_segments(0.0, 0.0, 30.0, 30.0))
    scan = sensor.scan(big, [15.0, 15.0, 0.3], rng)
    assert np.all(scan.ranges == 0.0)
    assert scan.quality is not None and np.all(scan.quality == 0.0)
    # 4 m × 40 m hall: the short walls are out of range, the long ones are not.
    hall = World2D(box_segments(0.0, 0.0, 40.0, 4.0))
    for _ in range(10):
        scan = sensor.scan(hall, [20.0, 2.0, 0.0], rng)
        assert scan.quality is not None
        assert float(scan.ranges.max()) < 12.0
        assert scan.ranges[0] == 0.0 and scan.ranges[180] == 0.0
        assert scan.quality[0] == 0.0 and scan.quality[180] == 0.0
        assert scan.ranges[90] == pytest.approx(2.0, abs=0.05)
        np.testing.assert_array_equal(scan.ranges == 0.0, scan.quality == 0.0)
    # The hallway world along a whole run: nothing at or beyond 12 m, nothing under 0.15 m.
    run = simulate_run(make_room_and_hallway(0), n_scans=60)
    ranges = np.concatenate([s.ranges for s in run.scans])
    assert float(ranges.max()) < 12.0
    assert float(ranges[ranges > 0].min()) >= 0.15
    quality = np.concatenate([s.quality for s in run.scans if s.quality is not None])
    assert quality.min() >= 0.0 and quality.max() <= 255.0
    np.testing.assert_array_equal(ranges == 0.0, quality == 0.0)


def test_dropout_fraction(square: World2D) -> None:
    sensor = RPLidarA1Model(dropout_prob=0.05)
    rng = np.random.default_rng(3)
    zero = np.mean(
        [np.mean(sensor.scan(square, [2.0, 2.0, 0.0], rng).ranges == 0.0) for _ in range(50)]
    )
    assert float(zero) == pytest.approx(0.05, abs=0.01)


def test_angle_offset_and_jitter(square: World2D) -> None:
    sensor = RPLidarA1Model(
        random_angle_offset=True,
        angle_jitter_sigma_rad=1e-3,
        range_noise_sigma_m=0.0,
        dropout_prob=0.0,
    )
    rng = np.random.default_rng(0)
    a, b = sensor.scan(square, [2.0, 2.0, 0.0], rng), sensor.scan(square, [2.0, 2.0, 0.0], rng)
    assert not np.allclose(a.angles, b.angles)
    assert np.all(np.diff(a.angles) > 0)
    offset = float(np.mean(a.angles - np.deg2rad(np.arange(360))))
    assert 0.0 <= offset < np.deg2rad(1.0)
    # Reported angles are the true beam directions: the points lie on the walls.
    pts = se2.transform_points([2.0, 2.0, 0.0], a.points())
    on_wall = np.min(np.abs(np.column_stack([pts, 4.0 - pts])), axis=1)
    assert float(on_wall.max()) < 1e-4


def test_ab_pair_relative_pose() -> None:
    for seed in range(3):
        scan_a, scan_b, rel = simulate_ab_pair(seed)
        np.testing.assert_allclose(rel, [0.095, 0.555, np.deg2rad(30.0)], atol=1e-12)
        np.testing.assert_allclose(rel, AB_DISPLACEMENT, atol=1e-12)
        assert scan_a.logged_pose is not None and scan_b.logged_pose is not None
        np.testing.assert_allclose(
            se2.between(scan_a.logged_pose, scan_b.logged_pose), rel, atol=1e-12
        )
        room = make_room(seed)
        assert np.all(
            room.clearance(np.stack([scan_a.logged_pose[:2], scan_b.logged_pose[:2]])) >= 0.3
        )
        assert np.mean(scan_a.ranges > 0) > 0.85 and np.mean(scan_b.ranges > 0) > 0.85


def test_run_is_closed_loop_with_documented_steps() -> None:
    world = make_room_and_hallway(0)
    run = simulate_run(world)
    gt = run.ground_truth.poses
    assert 300 <= len(run) <= 600
    assert len(run) == 312
    assert run.path_length_m == pytest.approx(37.3, abs=0.2)
    assert float(np.linalg.norm(gt[0, :2] - gt[-1, :2])) < 1.0
    assert float(np.linalg.norm(gt[0, :2] - gt[-1, :2])) <= 0.12 + 1e-9
    steps = np.linalg.norm(np.diff(gt[:, :2], axis=0), axis=1)
    turns = np.abs(se2.wrap_angle(np.diff(gt[:, 2])))
    assert float(steps.min()) >= 0.1 and float(steps.max()) <= 0.3
    assert float(steps.max()) == pytest.approx(0.12, abs=1e-9)
    assert float(np.rad2deg(turns.max())) <= 10.0
    assert float(np.rad2deg(turns.max())) == pytest.approx(np.rad2deg(0.12), abs=0.01)
    # Heading is the path tangent.
    tangent = np.arctan2(np.diff(gt[:, 1]), np.diff(gt[:, 0]))
    mid_heading = gt[:-1, 2] + 0.5 * se2.wrap_angle(np.diff(gt[:, 2]))
    # (exact on straight pieces and arcs; a step across an arc's end differs by < 0.03 rad)
    assert float(np.abs(se2.wrap_angle(tangent - mid_heading)).max()) < 0.03
    # The route stays clear of walls and goes round the whole hallway ring.
    assert float(world.clearance(gt[:, :2]).min()) >= 0.45
    assert gt[:, 0].min() == pytest.approx(-1.0, abs=1e-6)
    assert gt[:, 0].max() == pytest.approx(11.0, abs=1e-6)
    assert gt[:, 1].min() == pytest.approx(-1.0, abs=1e-6)
    assert gt[:, 1].max() == pytest.approx(7.0, abs=1e-6)
    # Timestamps at the scan rate, scans carry ground truth and odometry.
    np.testing.assert_allclose(np.diff(run.ground_truth.timestamps), 0.4)
    for k in (0, 100, 311):
        np.testing.assert_array_equal(run.scans[k].logged_pose, gt[k])
        np.testing.assert_array_equal(run.scans[k].odometry, run.odometry.poses[k])
        assert run.scans[k].index == k


def test_room_run_and_route_clearance_for_several_seeds() -> None:
    for seed in range(4):
        for world in (make_room(seed), make_room_and_hallway(seed)):
            run = simulate_run(world, seed=seed)
            gt = run.ground_truth.poses
            assert float(world.clearance(gt[:, :2]).min()) >= 0.45
            assert float(np.linalg.norm(gt[0, :2] - gt[-1, :2])) < 1.0
            valid = np.mean([np.mean(s.ranges > 0) for s in run.scans])
            assert valid > 0.9
    assert len(simulate_run(make_room(0))) == 103


def test_odometry_drift() -> None:
    world = make_room_and_hallway(0)
    exact = simulate_run(world, n_scans=100, odometry_noise=OdometryNoise.none())
    np.testing.assert_allclose(exact.odometry.poses, exact.ground_truth.poses, atol=1e-9)
    run = simulate_run(world, seed=0)
    odo, gt = run.odometry.poses, run.ground_truth.poses
    np.testing.assert_array_equal(odo[0], gt[0])
    end_error = float(np.linalg.norm(odo[-1, :2] - gt[-1, :2]))
    assert 0.05 < end_error < 3.0
    # Odometry increments stay close to the true ones (a few per cent of the step).
    inc_err = se2.between_many(odo[:-1], odo[1:]) - se2.between_many(gt[:-1], gt[1:])
    assert float(np.abs(inc_err[:, :2]).max()) < 0.02
    longer = simulate_run(world, n_scans=400)
    np.testing.assert_allclose(
        longer.ground_truth.poses[312], longer.ground_truth.poses[0], atol=0.13
    )


def test_many_scans_in_a_row() -> None:
    world = make_room_and_hallway(0)
    sensor = RPLidarA1Model()
    rng = np.random.default_rng(0)
    pose = np.array([4.5, 1.25, np.pi / 2])
    for _ in range(20):
        sensor.scan(world, pose, rng)
    # many scans in a row stay valid (their cost is measured by a benchmark, not asserted)
    for _ in range(200):
        scan = sensor.scan(world, pose, rng)
    assert (scan.ranges > 0).sum() > 0.5 * len(scan.ranges)
