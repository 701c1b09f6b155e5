"""Degeneracy handling: solution remapping in GN, the translational information shape of a match,
information-shaped odometry edges, and the pykdtree index."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from adaptive_slam.geometry import se2
from adaptive_slam.icp2d import IcpOptions, register
from adaptive_slam.icp2d.target import KDTree2D, TargetCloud, single_thread
from adaptive_slam.slam2d.pose_graph import PoseGraph2D, PoseGraphConfig
from adaptive_slam.slam2d.tracking import translation_shape


def corridor(length: float = 20.0, width: float = 2.0, step: float = 0.05) -> np.ndarray:
    """Two parallel walls along x (y = ±width/2): translation along x is unobservable."""
    x = np.arange(-length / 2, length / 2, step)
    return np.vstack(
        [
            np.column_stack([x, np.full_like(x, -width / 2)]),
            np.column_stack([x, np.full_like(x, width / 2)]),
        ]
    )


def test_remapping_keeps_the_unobservable_axis_at_the_initial_guess() -> None:
    target = corridor()
    true = se2.pose(0.0, 0.1, 0.02)
    source = se2.transform_points(se2.inverse(true), target[np.abs(target[:, 0]) < 6])
    initial = np.array([0.7, 0.0, 0.0])  # 0.7 m off along the corridor, 0.1 m across
    opts = IcpOptions(max_correspondence_distance_m=0.5, degeneracy_ratio=0.05)
    result = register(source, target, initial, variant="gn_p2pl", options=opts)
    assert abs(result.transform[0] - 0.7) < 1e-6  # along the axis: untouched
    assert abs(result.transform[1] - 0.1) < 5e-3  # across: corrected
    assert abs(result.transform[2] - 0.02) < 2e-3


def test_translation_shape_points_along_the_corridor() -> None:
    target = corridor()
    heading = 0.3
    # the scan looks at the corridor from a pose turned by `heading`
    true = se2.pose(0.2, 0.0, heading)
    source = se2.transform_points(se2.inverse(true), target[np.abs(target[:, 0]) < 6])
    result = register(
        source,
        TargetCloud(target),
        true,
        variant="gn_p2pl",
        options=IcpOptions(max_correspondence_distance_m=0.5, degeneracy_ratio=0.05),
    )
    shape = translation_shape(result, 1e-6)
    assert shape is not None
    evals, evecs = np.linalg.eigh(shape)
    assert evals[1] == 1.0 or abs(evals[1] - 1.0) < 1e-9
    assert evals[0] < 1e-3  # the axis is (almost) unconstrained
    weak_world = se2.rotation(heading) @ evecs[:, 0]  # scan frame -> corridor frame
    assert abs(abs(weak_world[0]) - 1.0) < 1e-3  # along x, the corridor's axis


def test_shaped_odometry_edge_lets_a_loop_correct_the_weak_axis_only() -> None:
    # two odometry edges that overestimate the motion along x by 1 m, then a loop back to node 0
    # saying node 2 is at (2, 0): with an isotropic edge the correction is shared between x and the
    # well-observed y; with an edge that is weak along x, x takes the correction and y stays put
    cfg = PoseGraphConfig(odom_sigma_xy_m=0.05, loop_sigma_xy_m=0.05, loop_cauchy_k=100.0)
    weak_x = np.diag([1e-4, 1.0])
    results = {}
    for name, shape in (("isotropic", None), ("shaped", weak_x)):
        g = PoseGraph2D(cfg)
        g.add_node(np.zeros(3))
        g.add_node(np.array([1.5, 0.0, 0.0]), np.array([1.5, 0.0, 0.0]), shape)
        g.add_node(np.array([3.0, 0.02, 0.0]), np.array([1.5, 0.02, 0.0]), shape)
        g.add_loop(0, 2, np.array([2.0, 0.0, 0.0]))
        results[name] = g.optimize(extra_iterations=3)
    shaped, iso = results["shaped"], results["isotropic"]
    assert abs(shaped[2, 0] - 2.0) < 0.01  # the loop fixed the unobservable axis
    assert abs(shaped[1, 0] - 1.0) < 0.02  # and spread it over the chain
    assert abs(iso[2, 0] - 2.0) > 0.2  # an isotropic edge fights the loop


def test_kdtree2d_matches_scipy_and_restores_thread_limits() -> None:
    from threadpoolctl import threadpool_info

    rng = np.random.default_rng(3)
    pts = rng.uniform(-10, 10, (2000, 2))
    queries = rng.uniform(-11, 11, (500, 2))
    d_ref, i_ref = cKDTree(pts).query(queries, k=3)
    d, i = KDTree2D(pts).query(queries, k=3)
    np.testing.assert_allclose(d, d_ref, atol=1e-12)
    np.testing.assert_array_equal(i, i_ref)
    before = [lib["num_threads"] for lib in threadpool_info() if lib["user_api"] == "openmp"]
    with single_thread(), single_thread():  # re-entrant
        inside = [lib["num_threads"] for lib in threadpool_info() if lib["user_api"] == "openmp"]
    after = [lib["num_threads"] for lib in threadpool_info() if lib["user_api"] == "openmp"]
    assert all(n == 1 for n in inside)
    assert after == before


def test_a_loop_the_graph_cannot_accommodate_is_pruned() -> None:
    cfg = PoseGraphConfig(loop_cauchy_k=1.0)
    g = PoseGraph2D(cfg)
    g.add_node(np.zeros(3))
    for i in range(1, 5):
        g.add_node(np.array([float(i), 0.0, 0.0]), np.array([1.0, 0.0, 0.0]))
    g.optimize()
    without = g.poses.copy()
    g.add_loop(0, 4, np.array([4.0, 3.0, 1.0]))  # contradicts every odometry edge
    g.optimize(extra_iterations=3)
    assert g.prune_last_loop(0.3, 0.05)
    assert g.n_loops == 0 and g.n_pruned == 1
    np.testing.assert_allclose(g.poses, without, atol=1e-6)
    g.add_loop(0, 4, np.array([4.0, 0.01, 0.0]))  # a consistent one stays
    g.optimize(extra_iterations=3)
    assert not g.prune_last_loop(0.3, 0.05)
    assert g.n_loops == 1
