"""Tests of the 2D SLAM: scan and map filters, the pose graph, and ``Slam2D`` on simulated runs.

The simulated hallway run (312 scans) is simulated once per module, and the two full-length SLAM
runs on it (scan2map with loop closure, scan2scan without) are shared through module fixtures.
Measured values behind the bounds are noted at each test.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import pytest
from numpy.typing import NDArray
from scipy.spatial import cKDTree

import adaptive_slam.pipeline
from adaptive_slam.datasets.scan import LaserScan
from adaptive_slam.errors import ConfigError
from adaptive_slam.geometry import se2
from adaptive_slam.geometry.trajectory import Trajectory2D
from adaptive_slam.metrics import ate
from adaptive_slam.pipeline import StepResult
from adaptive_slam.sim import SimulatedRun, make_room, make_room_and_hallway, simulate_run
from adaptive_slam.slam2d.config import LoopClosureConfig, Slam2DConfig, TrackingConfig
from adaptive_slam.slam2d.filters import (
    RedundancyFilteredMap,
    ScanFilterConfig,
    radius_outlier_filter,
    scan_to_points,
    thin_points,
)
from adaptive_slam.slam2d.pose_graph import PoseGraph2D, PoseGraphConfig
from adaptive_slam.slam2d.slam import Slam2D

FloatArray = NDArray[np.float64]


def min_pair_distance(points: FloatArray) -> float:
    """Smallest distance between two distinct points (inf for fewer than two points)."""
    if len(points) < 2:
        return float("inf")
    dist, _ = cKDTree(points).query(points, k=2)
    return float(dist[:, 1].min())


def with_tracking(config: Slam2DConfig, **changes: object) -> Slam2DConfig:
    return replace(config, tracking=replace(config.tracking, **changes))  # type: ignore[arg-type]


def without_loops(config: Slam2DConfig) -> Slam2DConfig:
    return replace(config, loop_closure=replace(config.loop_closure, enabled=False))


def run_slam(config: Slam2DConfig, scans: list[LaserScan]) -> tuple[Slam2D, list[StepResult]]:
    slam = Slam2D(config)
    return slam, [slam.step(scan) for scan in scans]


def reference_of(scans: list[LaserScan]) -> Trajectory2D:
    """The true poses of ``scans`` (their ``logged_pose``) at their timestamps."""
    poses = np.array([scan.logged_pose for scan in scans], dtype=float)
    return Trajectory2D(np.array([scan.timestamp for scan in scans]), poses)


# --------------------------------------------------------------------------------------------------
# Scan filter
# --------------------------------------------------------------------------------------------------


def test_scan_to_points_drops_and_counts_each_rule() -> None:
    ranges = np.array([np.nan, np.inf, 0.05, 1.0, 12.0, 13.0, 2.0, 3.0, 0.0, 4.0])
    quality = np.array([10, 10, 10, 200, 10, 10, 5, 150, 0, 90], dtype=float)
    angles = np.deg2rad(np.arange(10) * 10.0)
    angles[9] = np.nan  # a non-finite angle counts as a non-finite beam
    scan = LaserScan(ranges=ranges, angles=angles, quality=quality, max_range_m=12.0)
    points, stats = scan_to_points(scan, ScanFilterConfig(min_range_m=0.1, min_quality=50))
    # kept: 1.0 m at 30 deg and 3.0 m at 70 deg
    np.testing.assert_allclose(
        points,
        [
            [np.cos(np.deg2rad(30)), np.sin(np.deg2rad(30))],
            [3 * np.cos(np.deg2rad(70)), 3 * np.sin(np.deg2rad(70))],
        ],
        atol=1e-12,
    )
    assert stats.n_beams == 10
    assert stats.n_kept == 2
    assert stats.n_nonfinite == 3  # NaN range, inf range, NaN angle
    assert stats.n_out_of_range == 4  # 0.05 (< min), 12.0 (= max: no return), 13.0, 0.0
    assert stats.n_low_quality == 1  # 2.0 m with quality 5
    assert stats.n_kept + stats.n_nonfinite + stats.n_out_of_range + stats.n_low_quality == 10


def test_scan_to_points_max_range_config_and_sensor_limit() -> None:
    ranges = np.array([1.0, 4.9, 5.0, 7.0, 11.9])
    scan = LaserScan(ranges=ranges, angles=np.zeros(5), max_range_m=12.0)
    pts, stats = scan_to_points(scan, ScanFilterConfig(max_range_m=5.0))
    np.testing.assert_allclose(pts[:, 0], [1.0, 4.9])
    assert stats.n_out_of_range == 3
    # a configured limit beyond the sensor's cannot keep readings at the sensor's maximum
    scan_short = LaserScan(ranges=ranges, angles=np.zeros(5), max_range_m=7.0)
    pts, _ = scan_to_points(scan_short, ScanFilterConfig(max_range_m=30.0))
    np.testing.assert_allclose(pts[:, 0], [1.0, 4.9, 5.0])
    # quality ignored when min_quality is 0 or the scan has none
    _, stats = scan_to_points(scan, ScanFilterConfig(min_quality=100))
    assert stats.n_low_quality == 0 and stats.n_kept == 5


# --------------------------------------------------------------------------------------------------
# Map filters
# --------------------------------------------------------------------------------------------------


def test_thin_points_greedy_in_order() -> None:
    pts = np.array([[0.0, 0.0], [0.06, 0.0], [0.12, 0.0], [0.5, 0.5], [0.5, 0.55]])
    kept = thin_points(pts, 0.1)
    # 0.06 is dropped by 0.0; 0.12 is 0.06 from a *dropped* point and 0.12 from 0.0, so it stays
    np.testing.assert_array_equal(kept, pts[[0, 2, 3]])
    assert min_pair_distance(kept) >= 0.1
    np.testing.assert_array_equal(thin_points(pts, 0.0), pts)


@pytest.mark.parametrize("merge_every", [50, 4096])
def test_redundancy_map_never_leaves_close_points(merge_every: int) -> None:
    rng = np.random.default_rng(0)
    d_min = 0.1
    gmap = RedundancyFilteredMap(d_min, merge_every=merge_every)
    total = 0
    for _ in range(8):
        batch = rng.uniform(0.0, 3.0, (150, 2))
        total += gmap.insert(batch)
        assert min_pair_distance(gmap.points) >= d_min
    assert len(gmap) == total == len(gmap.points)
    assert 0 < total < 8 * 150
    # a point farther than d_min from every map point is kept, a closer one is not
    far = np.array([[10.0, 10.0]])
    assert gmap.insert(far) == 1
    assert gmap.insert(far + [0.5 * d_min, 0.0]) == 0
    assert gmap.insert(far + [1.5 * d_min, 0.0]) == 1
    np.testing.assert_array_equal(gmap.points[-2:], [[10.0, 10.0], [10.15, 10.0]])
    assert min_pair_distance(gmap.points) >= d_min


def test_redundancy_map_keeps_every_point_of_a_sparse_batch() -> None:
    grid = np.stack(np.meshgrid(np.arange(5.0), np.arange(4.0)), axis=-1).reshape(-1, 2) * 0.3
    gmap = RedundancyFilteredMap(0.1)
    assert gmap.insert(grid) == 20
    assert gmap.insert(grid + 0.05) == 0  # each 7 cm from a map point
    np.testing.assert_array_equal(gmap.points, grid)


def test_radius_outlier_filter() -> None:
    line = np.column_stack([np.linspace(0.0, 2.0, 21), np.zeros(21)])  # 0.1 m spacing
    isolated = np.array([[1.0, 1.0]])
    out = radius_outlier_filter(np.vstack([line, isolated]), radius_m=0.25, min_neighbours=1)
    np.testing.assert_array_equal(out, line)
    pair = np.array([[5.0, 5.0], [5.2, 5.0]])
    out = radius_outlier_filter(np.vstack([line, pair]), radius_m=0.25, min_neighbours=1)
    assert len(out) == 23  # a pair within R keeps each other
    out = radius_outlier_filter(np.vstack([line, pair]), radius_m=0.25, min_neighbours=2)
    np.testing.assert_array_equal(out, line)  # line points have >= 2 neighbours, the pair 1
    np.testing.assert_array_equal(radius_outlier_filter(isolated, 0.25, 0), isolated)


# --------------------------------------------------------------------------------------------------
# Pose graph
# --------------------------------------------------------------------------------------------------


def square_graph(
    config: PoseGraphConfig, loop: FloatArray | None, heading_error_deg: float = 3.0
) -> FloatArray:
    """Four 2 m odometry edges turning 90° + ``heading_error_deg`` each; optional loop edge 0→4."""
    odo = se2.pose(2.0, 0.0, np.deg2rad(90.0 + heading_error_deg))
    graph = PoseGraph2D(config)
    pose = np.zeros(3)
    graph.add_node(pose)
    for _ in range(4):
        pose = se2.compose(pose, odo)
        graph.add_node(pose, odo)
    if loop is not None:
        graph.add_loop(0, 4, loop)
        assert graph.n_loops == 1
    return graph.optimize(extra_iterations=3).copy()


def pose_distance(a: FloatArray, b: FloatArray) -> float:
    d = a - b
    d[..., 2] = se2.wrap_angle(d[..., 2])
    return float(np.abs(d).max())


def test_pose_graph_square_loop_closes() -> None:
    # heading error 3 deg per edge (12 deg at the end), odometry heading sigma 0.05 rad, so ~1
    # sigma per edge; loop kernel width 10 sigma. Measured end error: 0.29 m / 12 deg without the
    # loop edge, 0.3 mm / 0.12 deg with it.
    config = PoseGraphConfig(odom_sigma_theta_rad=0.05, loop_cauchy_k=10.0)
    open_chain = square_graph(config, None)
    closed = square_graph(config, np.zeros(3))
    np.testing.assert_allclose(open_chain[0], 0.0, atol=1e-9)  # anchored first node
    np.testing.assert_allclose(closed[0], 0.0, atol=1e-9)
    end_open = se2.between(open_chain[0], open_chain[4])
    end_closed = se2.between(closed[0], closed[4])
    assert np.hypot(*end_open[:2]) > 0.2
    assert np.hypot(*end_closed[:2]) < 0.01
    assert abs(np.degrees(se2.wrap_angle(end_closed[2]))) < 0.5
    assert np.hypot(*end_closed[:2]) < 0.1 * np.hypot(*end_open[:2])


def test_pose_graph_cauchy_kernel_downweights_a_wrong_loop() -> None:
    # measured: a wrong loop edge (3 m, 3 m, 1.5 rad) moves the poses by 7 mm with a narrow
    # kernel (k = 1 sigma), by 2.8 m with an almost quadratic one (k = 1000)
    wrong = se2.pose(3.0, 3.0, 1.5)
    base = PoseGraphConfig(odom_sigma_theta_rad=0.05, loop_cauchy_k=1.0)
    reference = square_graph(base, None)
    robust = square_graph(base, wrong)
    quadratic = square_graph(replace(base, loop_cauchy_k=1000.0), wrong)
    assert pose_distance(robust, reference) < 0.05
    assert pose_distance(quadratic, reference) > 1.0


def test_pose_graph_chain_without_loop() -> None:
    graph = PoseGraph2D()
    assert graph.add_node(np.zeros(3)) == 0
    assert graph.add_node(np.array([1.0, 0.0, 0.0]), np.array([1.0, 0.0, 0.0])) == 1
    poses = graph.optimize()
    assert len(graph) == 2
    np.testing.assert_allclose(poses, [[0, 0, 0], [1, 0, 0]], atol=1e-9)


def test_pose_graph_absolute_priors_move_a_loosely_held_chain() -> None:
    """``first_prior_sigmas`` loosens the first node's prior; ``add_prior`` ties a node to an
    absolute pose (a match on a saved map), and the chain follows it. With the default pinned
    first node, the same prior cannot move node 0."""
    info = np.diag([1 / 0.05**2, 1 / 0.05**2, 1 / 0.01**2])
    moved = {}
    for sigmas in (np.array([1.0, 1.0, 0.3]), None):
        graph = PoseGraph2D(first_prior_sigmas=sigmas)
        graph.add_node(np.zeros(3))
        graph.add_node(np.array([1.0, 0.0, 0.0]), np.array([1.0, 0.0, 0.0]))
        graph.optimize()
        graph.add_prior(1, np.array([1.3, 0.2, 0.0]), info)
        moved[sigmas is None] = graph.optimize(extra_iterations=2).copy()
    loose, pinned = moved[False], moved[True]
    np.testing.assert_allclose(loose[1], [1.3, 0.2, 0.0], atol=0.01)
    np.testing.assert_allclose(loose[0], [0.3, 0.2, 0.0], atol=0.01)  # the chain moved with it
    np.testing.assert_allclose(pinned[0], [0.0, 0.0, 0.0], atol=1e-6)


def test_pose_graph_requires_odometry_after_first_node() -> None:
    graph = PoseGraph2D()
    graph.add_node(np.zeros(3))
    with pytest.raises(ValueError, match="odometry"):
        graph.add_node(np.ones(3))


def test_pose_graph_usable_after_rejected_node() -> None:
    graph = PoseGraph2D()
    graph.add_node(np.zeros(3))
    with pytest.raises(ValueError, match="odometry"):
        graph.add_node(np.ones(3))
    assert len(graph) == 1
    graph.add_node(np.array([1.0, 0.0, 0.0]), np.array([1.0, 0.0, 0.0]))
    poses = graph.optimize()
    assert len(graph) == 2
    np.testing.assert_allclose(poses, [[0, 0, 0], [1, 0, 0]], atol=1e-9)


def test_pose_graph_replaces_the_last_odometry_edge() -> None:
    graph = PoseGraph2D()
    graph.add_node(np.zeros(3))
    graph.add_node(np.array([1.0, 0.0, 0.1]), np.array([1.0, 0.0, 0.1]))
    graph.optimize()
    graph.add_node(np.array([2.0, 0.0, 0.2]), np.array([1.0, 0.0, 0.1]))
    graph.optimize()
    moved = graph.replace_last_odometry(np.array([0.2, 1.5, 1.2])).copy()
    np.testing.assert_allclose(moved[:2], [[0, 0, 0], [1, 0, 0.1]], atol=1e-9)
    np.testing.assert_allclose(
        moved[2], se2.compose(np.array([1.0, 0.0, 0.1]), np.array([0.2, 1.5, 1.2])), atol=1e-6
    )
    # the chain goes on from the moved node
    graph.add_node(moved[2], np.array([1.0, 0.0, 0.0]))
    poses = graph.optimize()
    np.testing.assert_allclose(poses[3], se2.compose(moved[2], np.array([1.0, 0, 0])), atol=1e-6)
    # a node with a loop edge is not a leaf; a node not yet optimised has no edge to replace
    graph.add_loop(0, 3, se2.between(poses[0], poses[3]))
    graph.optimize()
    with pytest.raises(ValueError, match="loop edge"):
        graph.replace_last_odometry(np.zeros(3))
    graph.add_node(np.zeros(3), np.zeros(3))
    with pytest.raises(ValueError, match="no optimised odometry edge"):
        graph.replace_last_odometry(np.zeros(3))


# --------------------------------------------------------------------------------------------------
# Slam2D on the simulated hallway
# --------------------------------------------------------------------------------------------------


@dataclass
class HallwayResult:
    slam: Slam2D
    steps: list[StepResult]
    ate_rmse_m: float


@pytest.fixture(scope="module")
def hallway() -> SimulatedRun:
    return simulate_run(make_room_and_hallway(0), seed=0)


@pytest.fixture(scope="module")
def scan2map_run(hallway: SimulatedRun) -> HallwayResult:
    slam, steps = run_slam(Slam2DConfig(), hallway.scans)
    return HallwayResult(slam, steps, ate(hallway.ground_truth, slam.trajectory()).rmse_m)


@pytest.fixture(scope="module")
def scan2scan_run(hallway: SimulatedRun) -> HallwayResult:
    config = without_loops(with_tracking(Slam2DConfig(), mode="scan2scan"))
    slam, steps = run_slam(config, hallway.scans)
    return HallwayResult(slam, steps, ate(hallway.ground_truth, slam.trajectory()).rmse_m)


def test_hallway_scan2map_with_loop_closure(
    hallway: SimulatedRun, scan2map_run: HallwayResult
) -> None:
    slam = scan2map_run.slam
    assert len(hallway) == 312
    # measured: ATE RMSE 0.0059 m (max 0.015 m), 3 loop closures in 61 attempts, no fallback
    assert scan2map_run.ate_rmse_m < 0.05
    assert slam.counters["n_loop_closures"] > 0
    assert slam.counters["n_loop_closures"] == sum(
        bool(s.stats.get("loop_closed")) for s in scan2map_run.steps
    )
    assert slam.counters["n_scans"] == 312
    assert slam.counters["n_skipped_scans"] == 0
    assert len(slam.trajectory()) == 312
    assert slam.graph.n_loops == slam.counters["n_loop_closures"]
    # keyframes every 0.3 m or 0.26 rad over 37.4 m: between 37.4 / 0.3 / 2 and 37.4 / 0.12
    assert 60 < len(slam.keyframes) < 312
    # the first pose is the origin; the loop closes (the last pose within one step of the first
    # in the world, so within one step of the origin in the SLAM's frame)
    traj = slam.trajectory().poses
    np.testing.assert_allclose(traj[0], 0.0, atol=1e-9)
    assert np.hypot(*traj[-1, :2]) < 0.12 + 0.05


def test_loop_closure_adds_its_submap_to_the_local_map(hallway: SimulatedRun) -> None:
    # two runs in lockstep are identical until the first closure; there, tracking with the loop's
    # submap aligns the next scans to the old keyframes too, the other run to the recent ones alone
    on = Slam2D(Slam2DConfig())
    off_config = Slam2DConfig()
    off = Slam2D(
        replace(off_config, loop_closure=replace(off_config.loop_closure, track_loop_submaps=False))
    )
    for scan in hallway.scans:
        closed = bool(on.step(scan).stats.get("loop_closed"))
        off.step(scan)
        if closed:
            break
    else:
        pytest.fail("no loop closure on the hallway run")
    np.testing.assert_allclose(on.graph.poses, off.graph.poses)
    cand, kf, _ = on.graph.loops[-1]
    window = on.config.tracking.local_map_keyframes
    assert kf == len(on.keyframes) - 1 and cand < kf - window  # the candidate is not in the window
    assert len(on.local_map()) > len(off.local_map())
    old = se2.transform_points(on.graph.poses[cand], on.keyframes[cand].points)
    d_on = np.median(cKDTree(on.local_map()).query(old)[0])
    d_off = np.median(cKDTree(off.local_map()).query(old)[0])
    assert d_on <= on.config.tracking.local_map_voxel_m  # the old keyframe is in the local map
    assert d_on < d_off


def test_hallway_global_map_is_filtered(scan2map_run: HallwayResult) -> None:
    gmap = scan2map_run.slam.global_map()
    assert gmap.ndim == 2 and gmap.shape[1] == 2 and len(gmap) > 200
    assert min_pair_distance(gmap) >= Slam2DConfig().map_filter.d_min_m
    assert scan2map_run.slam.global_map() is gmap  # cached while no pose changes
    local = scan2map_run.slam.local_map()
    assert 0 < len(local)
    assert min_pair_distance(local) > 0.0


def test_hallway_scan2scan_without_loop_closure(
    scan2map_run: HallwayResult, scan2scan_run: HallwayResult
) -> None:
    slam = scan2scan_run.slam
    # measured: ATE RMSE 0.069 m (max 0.10 m), about 12x the scan2map + loop closure run
    assert scan2scan_run.ate_rmse_m < 0.2
    assert slam.counters["n_loop_attempts"] == 0
    assert slam.counters["n_loop_closures"] == 0
    assert slam.local_map().shape == (0, 2)  # no local map in scan2scan mode
    assert scan2map_run.ate_rmse_m < scan2scan_run.ate_rmse_m


def test_step_stats_record(scan2map_run: HallwayResult) -> None:
    first, later = scan2map_run.steps[0], scan2map_run.steps[10]
    assert first.stats["is_keyframe"] and not first.skipped
    np.testing.assert_array_equal(first.pose, np.zeros(3))
    for key in ("time_ms", "iterations", "n_correspondences", "inlier_ratio", "fallback"):
        assert key in later.stats
    assert later.stats["inlier_ratio"] > 0.9
    assert later.stats["n_points"] > 100


# --------------------------------------------------------------------------------------------------
# Large motion: every 5th / 8th scan of the hallway run
# --------------------------------------------------------------------------------------------------


def test_large_motion_every_fifth_scan(hallway: SimulatedRun) -> None:
    scans = hallway.scans[::5]
    truth = reference_of(scans)
    steps = se2.between_many(truth.poses[:-1], truth.poses[1:])
    assert np.hypot(steps[:, 0], steps[:, 1]).max() == pytest.approx(0.6, abs=1e-6)
    assert np.degrees(np.abs(steps[:, 2]).max()) > 30.0  # measured 34.4 deg
    slam, _ = run_slam(Slam2DConfig(), scans)
    # measured: ATE 0.0067 m; the two local hypotheses (constant velocity, no motion) suffice
    # here, so fallback="never" gives the same result on this stride (not asserted to differ)
    assert ate(truth, slam.trajectory()).rmse_m < 0.05


def test_large_motion_correlative_fallback_needed_every_eighth_scan(hallway: SimulatedRun) -> None:
    scans = hallway.scans[::8]
    truth = reference_of(scans)
    config = without_loops(Slam2DConfig())
    auto, _ = run_slam(config, scans)
    never, _ = run_slam(with_tracking(config, fallback="never"), scans)
    ate_auto = ate(truth, auto.trajectory()).rmse_m
    ate_never = ate(truth, never.trajectory()).rmse_m
    # measured: auto 0.0093 m with 5 fallbacks; never 4.7 m (lost at a turn)
    assert auto.counters["n_fallbacks"] > 0
    assert never.counters["n_fallbacks"] == 0
    assert never.counters["n_poor_matches"] > 0
    assert ate_auto < 0.05
    assert ate_never > 10 * ate_auto


def _fake_match(pose: list[float], ratio: float, transform: list[float] | None = None) -> object:
    from types import SimpleNamespace

    from adaptive_slam.slam2d.tracking import Match

    icp = SimpleNamespace(success=True, transform=np.array(transform or pose, dtype=float))
    return Match(np.array(pose, dtype=float), icp, ratio, False)  # type: ignore[arg-type]


def test_candidates_rank_by_inlier_ratio_less_the_distance_from_the_prediction() -> None:
    prediction = np.array([1.0, 0.0, 0.0])
    near = _fake_match([1.1, 0.0, 0.0], 0.85)  # 0.1 m from the prediction
    far = _fake_match([-0.8, 0.0, 0.1], 0.87)  # 1.8 m and 0.1 rad away, two points more
    ranked = Slam2D(Slam2DConfig())
    assert ranked.tracker.rank(near, prediction) == pytest.approx(0.85 - 0.05 * 0.1)  # type: ignore[arg-type]
    assert ranked.tracker.rank(near, prediction) > ranked.tracker.rank(far, prediction)  # type: ignore[arg-type]
    plain = Slam2D(with_tracking(Slam2DConfig(), prior_weight_per_m=None))
    assert plain.tracker.rank(far, prediction) > plain.tracker.rank(near, prediction)  # type: ignore[arg-type]


def test_an_odometry_prediction_ranks_with_the_odometry_prior_weight() -> None:
    near = _fake_match([1.1, 0.0, 0.0], 0.85)
    slam = Slam2D(with_tracking(Slam2DConfig(), use_odometry=True))
    beams = np.linspace(-np.pi / 2, np.pi / 2, 10)
    with_odom = LaserScan(np.ones(10), beams, odometry=np.array([0.0, 0.0, 0.0]))
    without = LaserScan(np.ones(10), beams)
    slam.tracker.predict(with_odom)  # the first odometry reading only starts the odometry
    prediction = slam.tracker.predict(replace(with_odom, odometry=np.array([1.0, 0.0, 0.0])))
    np.testing.assert_allclose(prediction, [1.0, 0.0, 0.0])
    assert slam.tracker.rank(near, prediction) == pytest.approx(0.85 - 0.3 * 0.1)  # type: ignore[arg-type]
    # a scan without odometry is predicted by constant velocity: the LiDAR-only weight
    slam.tracker.predict(without)
    assert slam.tracker.rank(near, prediction) == pytest.approx(0.85 - 0.05 * 0.1)  # type: ignore[arg-type]


def test_a_good_match_that_slid_far_from_its_guess_is_ranked_against_the_others(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    # the first hypothesis' ICP ends 1 m from its guess with a good inlier ratio: instead of
    # taking it, the other hypotheses and the correlative search are ranked against it; without
    # the check the slid match is taken at once
    guesses = [np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.0, 0.0])]
    results = {
        0: _fake_match([0.0, 0.0, 0.0], 0.93),  # slid back by 1 m
        1: _fake_match([1.02, 0.0, 0.0], 0.95),  # from the second guess: near the prediction
    }
    corr = _fake_match([-1.5, 0.0, 0.0], 0.96)

    def run(config: Slam2DConfig) -> tuple[object, Slam2D]:
        slam = Slam2D(config)
        slam.tracker.last_pose = np.zeros(3)
        calls = iter(range(10))
        monkeypatch.setattr(slam.tracker, "target_and_frame", lambda: (None, np.zeros(3)))
        monkeypatch.setattr(slam.tracker, "hypotheses", lambda prediction, frame: guesses)
        monkeypatch.setattr(slam.tracker, "refine", lambda *a, **k: results[next(calls)])
        monkeypatch.setattr(slam.tracker, "correlative", lambda *a, **k: [corr])
        return slam.tracker.match(np.zeros((5, 2)), np.array([1.0, 0.0, 0.0])), slam

    chosen, slam = run(Slam2DConfig())
    assert chosen is results[1] and slam.counters["n_slides"] == 1
    scan2scan = with_tracking(Slam2DConfig(), mode="scan2scan")
    assert not scan2scan.tracking.slide_check_enabled
    assert with_tracking(scan2scan, slide_check=True).tracking.slide_check_enabled
    unchecked, slam = run(with_tracking(Slam2DConfig(), slide_check=False))
    assert unchecked is results[0] and slam.counters["n_slides"] == 0


def test_correlative_peaks_refine_each_distinct_fit_of_a_repeating_corridor() -> None:
    # a corridor with a door every metre fits a metre ahead and behind as well as in place: with
    # correlative_peaks=3 the search returns all three, each refined by ICP, for the ranking to
    # choose from; by default only the best
    from adaptive_slam.icp2d.target import TargetCloud

    xs = np.arange(-10.0, 10.0, 0.05)
    walls = np.vstack([np.c_[xs, np.ones_like(xs)], np.c_[xs, -np.ones_like(xs)]])
    door = (np.abs(np.mod(walls[:, 0], 1.0) - 0.5) < 0.2) & (walls[:, 1] > 0)
    ys = np.arange(1.0, 1.5, 0.05)
    jambs = [
        np.c_[np.full_like(ys, c + side), ys] for c in np.arange(-9.5, 10.0) for side in (-0.2, 0.2)
    ]
    corridor = np.vstack([walls[~door], *jambs])  # the jambs make the along-axis observable
    scan = corridor[np.abs(corridor[:, 0]) < 4.0]
    target = TargetCloud(corridor, 5)
    slam = Slam2D(with_tracking(Slam2DConfig(), correlative_peaks=3))
    peaks = slam.tracker.correlative(scan, np.zeros(3), target, np.zeros(3))
    assert sorted(round(float(m.pose[0]), 2) for m in peaks) == [-1.0, 0.0, 1.0]
    assert all(m.fallback and m.inlier_ratio > 0.99 and m.icp.success for m in peaks)
    np.testing.assert_allclose([m.pose[1:] for m in peaks], 0.0, atol=1e-3)
    assert len(Slam2D().tracker.correlative(scan, np.zeros(3), target, np.zeros(3))) == 1
    # nonsense values are refused with the key's name
    for bad in ({"correlative_peaks": 0}, {"correlative_peak_ratio": 1.5}):
        with pytest.raises(ConfigError, match=next(iter(bad))):
            TrackingConfig(**bad)  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="free_space_weight"):
        TrackingConfig(free_space_weight=-1.0)


def _committed_off_by(
    scans: list[LaserScan], n: int, offset: FloatArray, rival_rank: float
) -> tuple[Slam2D, FloatArray]:
    """Track ``n`` room scans with ``revise_previous``, commit the last one ``offset`` (in its
    frame) off its tracked pose, and give it the tracked pose as runner-up with ``rival_rank``
    (relative to the committed pose's rank); returns the SLAM and the tracked pose."""
    from adaptive_slam.slam2d.tracking import Rival

    slam = Slam2D(with_tracking(without_loops(Slam2DConfig()), revise_previous=True))
    for scan in scans[: n - 1]:
        slam.step(scan)
    tracked = slam.track(scans[n - 1])
    good = tracked.pose.copy()
    before = slam.graph.poses[-1].copy()
    wrong = se2.compose(good, offset)
    tracked.pose = wrong
    slam.tracker.last_pose = wrong
    slam.tracker.motion = se2.between(before, wrong)
    slam.tracker.rival_candidate = Rival(
        good, se2.between(before, good), 0.9 + rival_rank, 0.9, None
    )
    slam.commit(tracked, keyframe=True)
    assert slam.tracker.rival is not None and slam.tracker.rival.keyframe == len(slam.keyframes) - 1
    return slam, good


def test_the_next_scan_revises_a_keyframe_committed_at_the_wrong_one_of_two_fits(
    room_scans: list[LaserScan],
) -> None:
    # scan 9 is committed 0.5 m / 8° off with its tracked (right) pose as a runner-up ranked 0.01
    # lower; scan 10 fits far better from the runner-up's map and motion, so the sum of the two
    # ranks revises keyframe 9: its pose moves back, the local map is rebuilt, and the trajectory
    # is right again
    slam, good = _committed_off_by(room_scans, 10, np.array([0.5, 0.0, 0.14]), -0.01)
    kf = len(slam.keyframes) - 1
    result = slam.step(room_scans[10])
    assert result.stats["revised_previous"]
    assert slam.counters["n_revision_checks"] == 1 and slam.counters["n_revisions"] == 1
    np.testing.assert_allclose(slam.graph.poses[kf], good, atol=1e-6)
    truth = reference_of(room_scans[:11])
    assert ate(truth, slam.trajectory()).rmse_m < 0.05
    # a runner-up far worse than the committed pose keeps it: nothing is revised
    slam, _ = _committed_off_by(room_scans, 10, np.array([0.5, 0.0, 0.14]), -2.0)
    result = slam.step(room_scans[10])
    assert not result.stats["revised_previous"] and slam.counters["n_revisions"] == 0
    assert slam.counters["n_revision_checks"] == 1


# --------------------------------------------------------------------------------------------------
# Pipeline protocol, parameters and skipped scans
# --------------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def room_scans() -> list[LaserScan]:
    return simulate_run(make_room(0), n_scans=20, seed=0).scans


def test_slam_implements_pipeline_protocol() -> None:
    slam = Slam2D()
    assert isinstance(slam, adaptive_slam.pipeline.Pipeline)
    names = [spec.name for spec in slam.param_space]
    assert set(names) == set(slam.params)
    for spec in slam.param_space:
        assert spec.low <= slam.params[spec.name] <= spec.high


def test_set_params_clamps_and_rejects_unknown(room_scans: list[LaserScan]) -> None:
    slam = Slam2D()
    for scan in room_scans[:3]:
        slam.step(scan)
    applied = slam.set_params(max_iterations=1000, min_inlier_ratio=0.0, keyframe_distance_m=0.5)
    assert applied == {"max_iterations": 100.0, "min_inlier_ratio": 0.1, "keyframe_distance_m": 0.5}
    assert slam.params["max_iterations"] == 100.0
    assert slam.config.tracking.icp.max_iterations == 100
    assert isinstance(slam.config.tracking.icp.max_iterations, int)
    assert slam.config.tracking.min_inlier_ratio == 0.1
    applied = slam.set_params(max_iterations=7.4)
    assert applied["max_iterations"] == 7.0  # integer parameter: rounded
    with pytest.raises(ConfigError, match="no_such_param"):
        slam.set_params(no_such_param=1.0)
    assert slam.params["max_iterations"] == 7.0  # unchanged by the failed call


def test_set_local_map_keyframes_rebuilds_local_map(room_scans: list[LaserScan]) -> None:
    slam, _ = run_slam(Slam2DConfig(), room_scans)
    assert len(slam.keyframes) >= 3
    before = len(slam.local_map())
    slam.set_params(local_map_keyframes=1)
    after = len(slam.local_map())
    assert after < before
    assert after <= len(slam.keyframes[-1].points)  # the last keyframe alone, voxel-thinned
    assert slam.params["local_map_keyframes"] == 1.0


def test_set_local_map_keyframes_before_first_scan() -> None:
    slam = Slam2D()
    assert slam.set_params(local_map_keyframes=5) == {"local_map_keyframes": 5.0}
    assert slam.params["local_map_keyframes"] == 5.0


def _broken_scans(template: LaserScan) -> list[LaserScan]:
    nan = replace(template, ranges=np.full(len(template), np.nan), index=100)
    zero = replace(template, ranges=np.zeros(len(template)), index=101)
    few = template.ranges.copy()
    few[5:] = 0.0  # 5 valid beams < min_points = 10
    return [nan, zero, replace(template, ranges=few, index=102)]


def test_invalid_scans_are_skipped_and_counted(room_scans: list[LaserScan]) -> None:
    slam = Slam2D()
    broken = _broken_scans(room_scans[0])
    first = slam.step(broken[0])  # before any valid scan
    assert first.skipped
    np.testing.assert_array_equal(first.pose, np.zeros(3))
    for scan in room_scans[:5]:
        slam.step(scan)
    last_pose = slam.step(room_scans[5]).pose
    for scan in broken:
        result = slam.step(scan)
        assert result.skipped
        assert "valid beams" in result.stats["skip_reason"]
        np.testing.assert_allclose(result.pose, last_pose)  # the last estimate, unchanged
    after = slam.step(room_scans[6])
    assert not after.skipped
    c = slam.counters
    assert c["n_skipped_scans"] == 4
    assert c["n_scans"] == 7
    assert c["n_invalid_beams"] == 2 * len(room_scans[0])  # the two all-NaN scans
    assert len(slam.trajectory()) == 7
    truth = reference_of(room_scans[:7])
    rel = se2.between(truth.poses[0], truth.poses[6])
    np.testing.assert_allclose(after.pose[:2], rel[:2], atol=0.03)


def test_empty_scan_is_skipped() -> None:
    slam = Slam2D()
    result = slam.step(LaserScan(ranges=np.zeros(0), angles=np.zeros(0)))
    assert result.skipped and slam.counters["n_skipped_scans"] == 1
    assert len(slam.trajectory()) == 0
    assert slam.global_map().shape == (0, 2)


def test_config_dataclass_defaults_are_frozen() -> None:
    config = Slam2DConfig()
    assert isinstance(config.tracking, TrackingConfig)
    assert isinstance(config.loop_closure, LoopClosureConfig)
    with pytest.raises(AttributeError):
        config.tracking.mode = "scan2scan"  # type: ignore[misc]


def test_loop_closure_defaults_follow_the_mode() -> None:
    from adaptive_slam.slam2d.config import Slam2DConfig, TrackingConfig

    assert Slam2DConfig().loop_closure_enabled  # scan2map by default
    s2s = Slam2DConfig(tracking=TrackingConfig(mode="scan2scan"))
    assert not s2s.loop_closure_enabled
    forced = replace(s2s, loop_closure=replace(s2s.loop_closure, enabled=True))
    assert forced.loop_closure_enabled
