"""The free-space test of the local map's keyframes (adaptive_slam.slam2d.visibility) and the
rank term it feeds (``slam.tracking.free_space_weight``)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from adaptive_slam.geometry import se2
from adaptive_slam.sim import make_room, simulate_run
from adaptive_slam.slam2d.config import Slam2DConfig
from adaptive_slam.slam2d.slam import Slam2D
from adaptive_slam.slam2d.visibility import RangeView, seen_through_any


def half_circle(radius: float, n: int = 181) -> np.ndarray:
    """A 180° scan (every degree) of a round wall ``radius`` metres away."""
    a = np.radians(np.linspace(-90.0, 90.0, n))
    return radius * np.stack([np.cos(a), np.sin(a)], axis=1)


def test_points_short_of_a_beam_are_seen_through_and_others_are_not() -> None:
    view = RangeView.from_points(half_circle(5.0))
    assert np.isclose(view.angle_tolerance, np.radians(1.5))
    queries = np.array(
        [
            [3.0, 0.0],  # 2 m short of the wall: seen through
            [4.8, 0.0],  # within the 0.3 m margin of the wall: not
            [6.0, 0.0],  # behind the wall: not observed
            [-3.0, 0.0],  # behind the sensor, outside the 180° field of view: not observed
            [0.0, 4.0],  # on the last beam (+90°), 1 m short: seen through
        ]
    )
    np.testing.assert_array_equal(
        view.seen_through(queries, 0.3), [True, False, False, False, True]
    )
    # a wider margin spares the 1 m-short point too
    assert not view.seen_through(queries[4:], 1.5)[0]


def test_a_gap_between_beams_is_not_observed() -> None:
    pts = half_circle(5.0)
    keep = np.abs(np.degrees(np.arctan2(pts[:, 1], pts[:, 0]))) > 10.5  # no beams within ±10°
    view = RangeView.from_points(pts[keep])
    queries = np.array([[3.0, 0.0], [3.0 * np.cos(0.3), 3.0 * np.sin(0.3)]])  # 0° and 17°
    np.testing.assert_array_equal(view.seen_through(queries, 0.3), [False, True])


def test_a_beam_next_to_a_nearer_one_counts_at_the_nearer_range() -> None:
    # one beam reaches 9 m through a doorway between 5 m beams: a point 6 m out along it lies
    # next to the door frame, within a beam of the 5 m returns, and is not taken as seen through
    pts = half_circle(5.0)
    pts[90] *= 9.0 / 5.0
    view = RangeView.from_points(pts)
    assert not view.seen_through(np.array([[6.0, 0.0]]), 0.3)[0]
    assert view.seen_through(np.array([[4.0, 0.0]]), 0.3)[0]


def test_views_are_tested_in_their_sensor_frames() -> None:
    view = RangeView.from_points(half_circle(5.0))
    # the sensor sits at (10, 0) looking along −x: its free space is the half disc towards x < 10
    views = [(np.array([10.0, 0.0, np.pi]), view)]
    queries = np.array([[7.0, 0.0], [13.0, 0.0], [10.0, 3.0]])
    np.testing.assert_array_equal(seen_through_any(queries, views, 0.3), [True, False, True])
    assert not seen_through_any(np.zeros((0, 2)), views, 0.3).any()
    assert not seen_through_any(queries, [], 0.3).any()


def test_free_space_weight_lowers_the_rank_of_a_pose_through_the_walls() -> None:
    scans = simulate_run(make_room(0), n_scans=12, seed=0).scans
    config = Slam2DConfig()
    slam = Slam2D(replace(config, tracking=replace(config.tracking, free_space_weight=2.0)))
    for scan in scans[:-1]:
        slam.step(scan)
    tracked = slam.track(scans[-1])  # aligned against the local map, not yet committed
    chosen = next(c for c in slam.tracker.candidates if np.allclose(c.pose, tracked.pose))
    assert chosen.conflict_ratio < 0.02
    # the same scan put 1.5 m off (one ICP step moves it at most 0.2 m): its points fall inside
    # the room the keyframes saw through, and the rank drops by the weight times that share
    off = se2.compose(tracked.pose, np.array([1.5, 0.0, 0.0]))
    target, frame = slam.tracker.target_and_frame()
    icp = replace(slam.config.tracking.icp, max_iterations=1)
    moved = slam.tracker.refine(tracked.points, target, se2.between(frame, off), frame, False, icp)
    assert moved.conflict_ratio > 0.1
    d = se2.between(tracked.pose, moved.pose)
    prior = 0.05 * (np.hypot(d[0], d[1]) + abs(d[2]))  # prior_weight_per_m, prior_m_per_rad = 1
    drop = slam.tracker.rank(moved, tracked.pose) - (moved.inlier_ratio - prior)
    np.testing.assert_allclose(drop, -2.0 * moved.conflict_ratio, atol=1e-6)
    slam.commit(tracked)
    # with the weight at 0 (the default) nothing is computed and the rank is the inlier ratio's
    plain = Slam2D()
    for scan in scans:
        plain.step(scan)
    assert all(c.conflict_ratio == 0.0 for c in plain.tracker.candidates)
