"""Tests of the 2D scan matchers (``register``: svd, gn_p2p, gn_p2pl) and the correlative matcher.

Measured values behind the tolerances are noted at each test (``adaptive-slam icp-ab`` and the
same calls as below, numpy/scipy of the project venv).
"""

from __future__ import annotations

from collections.abc import Callable
from functools import cache

import numpy as np
import pytest
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from adaptive_slam.errors import RegistrationError
from adaptive_slam.geometry import se2
from adaptive_slam.icp2d import (
    VARIANTS,
    CorrelativeOptions,
    IcpOptions,
    LikelihoodGrid,
    TargetCloud,
    correlative_match,
    estimate_normals_2d,
    register,
)
from adaptive_slam.icp2d.matchers import (
    _gn_p2p_closed_form,
    _gn_p2p_system,
    _gn_p2pl_system,
    _gn_update,
)
from adaptive_slam.sim import RPLidarA1Model, make_room, simulate_ab_pair
from adaptive_slam.slam2d.filters import ScanFilterConfig, scan_to_points

FloatArray = NDArray[np.float64]

AB_FILTER = ScanFilterConfig(min_range_m=0.15)


@cache
def ab_points(seed: int) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Points of scans A and B of the paper's A/B pair and B's true pose in A's frame."""
    scan_a, scan_b, true = simulate_ab_pair(seed)
    pts_a, _ = scan_to_points(scan_a, AB_FILTER)
    pts_b, _ = scan_to_points(scan_b, AB_FILTER)
    return pts_a, pts_b, true


def pose_error(estimate: FloatArray, truth: FloatArray) -> tuple[float, float]:
    """Translation error (m) and absolute heading error (rad) of ``estimate`` against ``truth``."""
    e = np.asarray(estimate, dtype=float) - np.asarray(truth, dtype=float)
    return float(np.hypot(e[0], e[1])), float(abs(se2.wrap_angle(e[2])))


def mean_nn_distance(transform: FloatArray, source: FloatArray, target: FloatArray) -> float:
    """Mean distance from the moved source points to their nearest target points."""
    dist, _ = cKDTree(target).query(se2.transform_points(transform, source), k=1)
    return float(np.mean(dist))


def random_lines(rng: np.random.Generator, n_per_line: int = 200) -> FloatArray:
    """Points at random positions along three non-parallel segments (m).

    Random, not evenly spaced, positions: with an even spacing a shift by one spacing along a line
    is an exact local minimum of point-to-point ICP (measured: 400 evenly spaced points per line
    leave svd / gn_p2p 2 cm off), which is aliasing of the test data, not a matcher error.
    """
    segments = [((0.0, 0.0), (4.0, 0.0)), ((0.0, 0.5), (0.0, 4.0)), ((1.0, 3.5), (3.5, 2.0))]
    parts = []
    for a, b in segments:
        s = np.sort(rng.uniform(0.0, 1.0, n_per_line))
        parts.append(np.asarray(a) + s[:, None] * (np.asarray(b) - np.asarray(a)))
    return np.vstack(parts)


# --------------------------------------------------------------------------------------------------
# The paper's A/B experiment
# --------------------------------------------------------------------------------------------------

# Measured errors from identity (translation cm / heading deg / iterations):
#   seed 0: svd 1.79 / 0.14 / 16, gn_p2p 1.69 / 0.54 / 26, gn_p2pl 0.20 / 0.048 / 9
#   seed 1: svd 0.61 / 0.11 / 22, gn_p2p 0.69 / 0.20 / 27, gn_p2pl 0.17 / 0.023 / 100 (2-cycle)
#   seed 2: svd 0.62 / 0.26 / 25, gn_p2p 0.70 / 0.23 / 30, gn_p2pl 0.09 / 0.002 / 9
AB_TOLERANCE = {"svd": (0.05, 1.0), "gn_p2p": (0.05, 1.0), "gn_p2pl": (0.02, 0.5)}  # m, deg


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("variant", VARIANTS)
def test_ab_pair_recovered_from_identity(variant: str, seed: int) -> None:
    pts_a, pts_b, true = ab_points(seed)
    np.testing.assert_allclose(true, [0.095, 0.555, np.deg2rad(30.0)], atol=1e-12)
    result = register(pts_b, TargetCloud(pts_a), None, variant=variant)
    assert result.success
    trans, rot = pose_error(result.transform, true)
    tol_m, tol_deg = AB_TOLERANCE[variant]
    assert trans < tol_m
    assert np.degrees(rot) < tol_deg
    # the mean correspondence error ends near the sensor noise (sigma 1 cm; measured 2.3-3.1 cm)
    assert result.final_error < 0.04
    assert result.error_history[0] > 5 * result.final_error  # started far off (~0.5 m)


@pytest.mark.parametrize(
    "seed",
    [
        0,
        1,
        2,
    ],
)
def test_ab_point_to_plane_needs_fewest_iterations(seed: int) -> None:
    pts_a, pts_b, _ = ab_points(seed)
    iterations = {v: register(pts_b, pts_a, variant=v).iterations for v in VARIANTS}
    assert iterations["gn_p2pl"] < iterations["svd"]
    assert iterations["gn_p2pl"] < iterations["gn_p2p"]


def test_ab_point_to_plane_settles_within_ten_iterations_on_every_seed() -> None:
    # What holds on seed 1 despite the 2-cycle: 10 iterations give the final accuracy already.
    for seed in range(3):
        pts_a, pts_b, true = ab_points(seed)
        short = register(pts_b, pts_a, variant="gn_p2pl", max_iterations=10)
        trans, rot = pose_error(short.transform, true)
        assert trans < 0.005
        assert np.degrees(rot) < 0.1


# --------------------------------------------------------------------------------------------------
# Exact recovery, Jacobians and the normal-equation systems
# --------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("variant", VARIANTS)
def test_exact_recovery_noise_free(variant: str) -> None:
    # measured: every variant < 1e-14 m / rad (svd/gn_p2p 16 iterations, gn_p2pl 4)
    rng = np.random.default_rng(0)
    target = random_lines(rng)
    true = se2.pose(0.2, -0.1, np.deg2rad(5.0))
    source = se2.transform_points(se2.inverse(true), target)
    result = register(source, target, variant=variant)
    assert result.success and result.converged
    trans, rot = pose_error(result.transform, true)
    assert trans < 1e-3
    assert rot < 1e-3
    assert result.final_error < 1e-6
    assert result.inlier_ratio == 1.0
    assert result.n_correspondences == len(source)


def _p2p_residuals(x: FloatArray, q: FloatArray, p: FloatArray) -> FloatArray:
    return (se2.transform_points(x, q) - p).reshape(-1)  # [rx0, ry0, rx1, ry1, ...]


def _p2pl_residuals(x: FloatArray, q: FloatArray, p: FloatArray, n: FloatArray) -> FloatArray:
    return np.einsum("ij,ij->i", se2.transform_points(x, q) - p, n)


def _numeric_jacobian(
    fun: Callable[[FloatArray], FloatArray], x: FloatArray, h: float = 1e-6
) -> FloatArray:
    """Central-difference Jacobian (M, 3) of a residual function of the pose [x, y, θ]."""
    cols = []
    for k in range(3):
        dx = np.zeros(3)
        dx[k] = h
        cols.append((fun(x + dx) - fun(x - dx)) / (2 * h))
    return np.column_stack(cols)


@pytest.mark.parametrize("weighted", [False, True])
def test_gn_point_to_point_system_matches_finite_differences(weighted: bool) -> None:
    rng = np.random.default_rng(1)
    q = rng.uniform(-3, 3, (25, 2))
    p = rng.uniform(-3, 3, (25, 2))
    x = np.array([0.3, -0.2, 0.7])
    w = rng.uniform(0.1, 1.0, 25) if weighted else None
    jac = _numeric_jacobian(lambda v: _p2p_residuals(v, q, p), x)
    r = _p2p_residuals(x, q, p)
    wr = np.ones(50) if w is None else np.repeat(w, 2)  # one weight per point, both components
    hess, grad = _gn_p2p_system(x, q, p, w)
    np.testing.assert_allclose(hess, jac.T @ (jac * wr[:, None]), rtol=1e-7, atol=1e-7)
    np.testing.assert_allclose(grad, jac.T @ (wr * r), rtol=1e-7, atol=1e-7)


@pytest.mark.parametrize("weighted", [False, True])
def test_gn_point_to_point_closed_form_step_equals_the_general_solve(weighted: bool) -> None:
    # the inner loop's closed-form Schur step is the same Δx = −H⁻¹g as numpy's 3×3 solve
    rng = np.random.default_rng(3)
    q = rng.uniform(-3, 3, (30, 2))
    p = q + rng.normal(0.0, 0.05, (30, 2)) + [0.2, -0.1]
    x = np.array([0.1, 0.05, 3.1])
    w = rng.uniform(0.1, 1.0, 30) if weighted else None
    hess, grad = _gn_p2p_system(x, q, p, w)
    fast = _gn_p2p_closed_form(x, hess, grad)
    general = _gn_update(x, hess, grad, IcpOptions())
    assert fast is not None and general is not None
    np.testing.assert_allclose(fast[0], general[0], rtol=0, atol=1e-12)
    assert -np.pi <= fast[0][2] < np.pi  # wrapped like the general step
    # all source points in one spot: no rotation information, singular in both
    one = np.repeat(q[:1], 30, axis=0)
    hess, grad = _gn_p2p_system(x, one, p, None)
    assert _gn_p2p_closed_form(x, hess, grad) is None
    assert _gn_update(x, hess, grad, IcpOptions()) is None


@pytest.mark.parametrize("weighted", [False, True])
def test_gn_point_to_plane_system_matches_finite_differences(weighted: bool) -> None:
    rng = np.random.default_rng(2)
    q = rng.uniform(-3, 3, (25, 2))
    p = rng.uniform(-3, 3, (25, 2))
    ang = rng.uniform(-np.pi, np.pi, 25)
    n = np.column_stack([np.cos(ang), np.sin(ang)])
    x = np.array([-0.4, 0.25, -1.1])
    w = rng.uniform(0.1, 1.0, 25) if weighted else None
    jac = _numeric_jacobian(lambda v: _p2pl_residuals(v, q, p, n), x)
    r = _p2pl_residuals(x, q, p, n)
    wv = np.ones(25) if w is None else w
    hess, grad = _gn_p2pl_system(x, q, p, n, w)
    np.testing.assert_allclose(hess, jac.T @ (jac * wv[:, None]), rtol=1e-7, atol=1e-7)
    np.testing.assert_allclose(grad, jac.T @ (wv * r), rtol=1e-7, atol=1e-7)


# --------------------------------------------------------------------------------------------------
# Degenerate input and argument checking
# --------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("variant", VARIANTS)
def test_too_few_correspondences_is_a_failed_result(variant: str) -> None:
    pts_a, pts_b, _ = ab_points(0)
    initial = np.array([0.05, -0.02, 0.1])
    result = register(pts_b, pts_a, initial, variant=variant, max_correspondence_distance_m=1e-6)
    assert not result.success
    assert result.n_correspondences == 0
    assert result.iterations == 0
    np.testing.assert_allclose(result.transform, initial, atol=1e-15)  # the initial guess
    two = register(pts_b[:2], pts_a, variant=variant)
    assert not two.success
    assert two.n_correspondences == 2
    empty = register(np.zeros((0, 2)), pts_a, variant=variant)
    assert not empty.success and empty.inlier_ratio == 0.0


@pytest.mark.parametrize("variant", VARIANTS)
def test_nan_source_points_are_ignored(variant: str) -> None:
    pts_a, pts_b, _ = ab_points(2)
    dirty = pts_b.copy()
    dirty[::7] = np.nan
    dirty[3, 1] = np.inf
    clean = dirty[np.all(np.isfinite(dirty), axis=1)]
    with_nan = register(dirty, pts_a, variant=variant)
    without = register(clean, pts_a, variant=variant)
    np.testing.assert_allclose(with_nan.transform, without.transform, atol=1e-12)
    assert with_nan.n_correspondences == without.n_correspondences == len(clean)
    assert with_nan.inlier_ratio == pytest.approx(1.0)  # the share of the *finite* points
    assert np.isfinite(with_nan.final_error)


def test_bad_arguments_raise_registration_error() -> None:
    pts_a, pts_b, _ = ab_points(0)
    with pytest.raises(RegistrationError, match="unknown variant 'icp'"):
        register(pts_b, pts_a, variant="icp")
    with pytest.raises(RegistrationError, match="unknown ICP option"):
        register(pts_b, pts_a, no_such_option=1)
    with pytest.raises(RegistrationError, match="max_iterations"):
        register(pts_b, pts_a, max_iterations=0)
    with pytest.raises(RegistrationError, match="robust_kernel"):
        register(pts_b, pts_a, robust_kernel="tukey")
    with pytest.raises(RegistrationError, match="kernel_scale_m"):
        IcpOptions(kernel_scale_m=0.0)
    with pytest.raises(RegistrationError, match="min_correspondences"):
        IcpOptions(min_correspondences=2)
    with pytest.raises(RegistrationError, match=r"shape \(N, 2\)"):
        register(np.zeros((5, 3)), pts_a)
    with pytest.raises(RegistrationError, match=r"shape \(N, 2\)"):
        register(pts_b, np.zeros(6))


@pytest.mark.parametrize("variant", ["gn_p2p", "gn_p2pl"])
def test_singular_system_at_first_iteration_is_not_success(variant: str) -> None:
    wall = np.column_stack([np.linspace(0.0, 2.0, 41), np.zeros(41)])
    # gn_p2p: three identical source points (no rotation information); gn_p2pl: one straight wall
    # (no information along it). Both give a rank-deficient H at the first step.
    source = np.ones((3, 2)) if variant == "gn_p2p" else wall + [0.05, 0.02]
    result = register(source, wall, variant=variant)
    assert result.iterations == 0
    assert "singular" in result.message
    assert not result.success


# --------------------------------------------------------------------------------------------------
# Robust kernel, normals, SVD safeguard
# --------------------------------------------------------------------------------------------------


def _source_with_outliers(seed: int) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Target lines, a source of the transformed lines plus 20 % gross outliers 2-5 m from any
    target point, and the true transform."""
    rng = np.random.default_rng(seed)
    target = random_lines(rng)
    true = se2.pose(0.2, -0.1, np.deg2rad(5.0))
    inliers = se2.transform_points(se2.inverse(true), target)
    tree = cKDTree(target)
    n_out = len(inliers) // 4  # 150 of 750 points: 20 %
    outliers: list[FloatArray] = []
    while len(outliers) < n_out:
        cand = rng.uniform(-5.0, 9.0, 2)
        d, _ = tree.query(se2.transform_points(true, cand[None])[0])
        if 2.0 <= d <= 5.0:
            outliers.append(cand)
    source = np.vstack([inliers, np.array(outliers)])
    return source[rng.permutation(len(source))], target, true


@pytest.mark.parametrize("seed", [0, 1])
@pytest.mark.parametrize("variant", VARIANTS)
def test_cauchy_kernel_with_gate_rejects_gross_outliers(variant: str, seed: int) -> None:
    # measured (seeds 0-3): no kernel, no gate: svd/gn_p2p 3-30 cm off, gn_p2pl > 1 m;
    # cauchy alone: svd/gn_p2p < 3e-5 m, gn_p2pl < 3e-3 m; cauchy + 1 m gate: < 1e-14 m
    source, target, true = _source_with_outliers(seed)
    plain_t, _ = pose_error(register(source, target, variant=variant).transform, true)
    cauchy_t, _ = pose_error(
        register(source, target, variant=variant, robust_kernel="cauchy").transform, true
    )
    robust = register(
        source, target, variant=variant, robust_kernel="cauchy", max_correspondence_distance_m=1.0
    )
    robust_t, robust_r = pose_error(robust.transform, true)
    assert plain_t > 0.02
    assert cauchy_t < 0.1 * plain_t
    assert robust_t < 1e-6 and robust_r < 1e-6
    assert robust.inlier_ratio == pytest.approx(0.8, abs=1e-9)  # exactly the inliers matched


def test_normals_of_a_line() -> None:
    t = np.linspace(-1.0, 1.0, 21)
    pts = np.column_stack([t, 2.0 * t])
    normals = estimate_normals_2d(pts, cKDTree(pts), k=5)
    expected = np.array([2.0, -1.0]) / np.sqrt(5.0)
    np.testing.assert_allclose(np.abs(normals @ expected), 1.0, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0, atol=1e-12)
    vertical = np.column_stack([np.full(10, 3.0), np.linspace(0.0, 1.0, 10)])
    n_vert = estimate_normals_2d(vertical, cKDTree(vertical), k=4)
    np.testing.assert_allclose(np.abs(n_vert[:, 0]), 1.0, atol=1e-12)
    assert estimate_normals_2d(np.zeros((0, 2)), cKDTree(np.zeros((1, 2)))).shape == (0, 2)
    cloud = TargetCloud(pts, normal_neighbours=5)
    assert cloud.normals is cloud.normals  # computed once, then cached
    np.testing.assert_allclose(np.abs(cloud.normals @ expected), 1.0, atol=1e-12)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_svd_keeps_last_valid_transform(seed: int) -> None:
    pts_a, pts_b, _ = ab_points(seed)
    result = register(pts_b, pts_a, variant="svd")
    # on every A/B seed the SVD loop stops on an increase of the error (measured)
    assert result.message.startswith("error increased")
    assert result.converged
    assert np.all(np.diff(result.error_history) <= 0.0)
    # the returned transform is the one the last (smallest) recorded error belongs to
    assert mean_nn_distance(result.transform, pts_b, pts_a) == pytest.approx(
        result.final_error, rel=1e-9
    )
    assert result.final_error == min(result.error_history)


@pytest.mark.parametrize("variant", ["gn_p2p", "gn_p2pl"])
def test_gn_final_error_belongs_to_returned_transform(variant: str) -> None:
    pts_a, pts_b, _ = ab_points(0)
    result = register(pts_b, pts_a, variant=variant)
    assert mean_nn_distance(result.transform, pts_b, pts_a) == pytest.approx(
        result.final_error, rel=1e-9
    )
    assert result.hessian.shape == (3, 3)
    assert np.all(np.linalg.eigvalsh(result.hessian) > 0)  # a well constrained room scan


# --------------------------------------------------------------------------------------------------
# Correlative matcher
# --------------------------------------------------------------------------------------------------

ROOM_POSE_A = np.array([4.0, 3.2, 0.0])
NO_PRIOR = CorrelativeOptions(prior_sigma_xy_m=None, prior_sigma_theta_rad=None)


@cache
def room_pair(dx: float, dy: float, dtheta_deg: float) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Two simulated room scans, B = A ⊕ (dx, dy, dθ): points of A, points of B, the offset."""
    world = make_room(0)
    offset = se2.pose(dx, dy, np.deg2rad(dtheta_deg))
    pose_b = se2.compose(ROOM_POSE_A, offset)
    assert np.all(world.clearance(np.stack([ROOM_POSE_A[:2], pose_b[:2]])) >= 0.5)
    rng = np.random.default_rng(0)
    sensor = RPLidarA1Model()
    pts_a, _ = scan_to_points(sensor.scan(world, ROOM_POSE_A, rng), AB_FILTER)
    pts_b, _ = scan_to_points(sensor.scan(world, pose_b, rng), AB_FILTER)
    return pts_a, pts_b, offset


def test_local_icp_from_identity_misses_the_large_offset() -> None:
    pts_a, pts_b, true = room_pair(0.9, -0.6, 55.0)
    # measured: local ICP from identity ends 1.5-1.7 m and 34-46 deg off for all three variants
    # (on the off-grid offset below one variant does get within 4 cm, so it is not checked there)
    for variant in VARIANTS:
        trans, rot = pose_error(register(pts_b, pts_a, variant=variant).transform, true)
        assert trans > 1.0 and np.degrees(rot) > 20.0


@pytest.mark.parametrize("offset", [(0.9, -0.6, 55.0), (0.87, -0.62, 54.6)])
def test_correlative_finds_large_offset_and_icp_refines(offset: tuple[float, float, float]) -> None:
    pts_a, pts_b, true = room_pair(*offset)
    opts = NO_PRIOR
    coarse = correlative_match(pts_b, pts_a, None, opts)
    # measured: exact on the grid-aligned offset, 0.03 / 0.02 m and 0.4 deg on the other one
    err = np.abs(coarse.transform - true)
    assert err[0] <= opts.resolution_m + 1e-9 and err[1] <= opts.resolution_m + 1e-9
    assert abs(se2.wrap_angle(err[2])) <= opts.angular_step_rad + 1e-9
    assert coarse.score > 0.8  # measured 0.88-0.91
    refined = register(pts_b, pts_a, coarse.transform, variant="gn_p2pl")
    trans, rot = pose_error(refined.transform, true)
    assert trans < 0.02  # measured 1.1-2.2 mm
    assert np.degrees(rot) < 0.5  # measured 0.03-0.05 deg


def test_correlative_tight_prior_prefers_a_wrong_pose_near_the_guess() -> None:
    # The default prior (sigma 1 m / 0.5 rad) weighs a 55 deg turn by ~0.09, so a worse fit near
    # the initial guess wins: the documented purpose of the prior, shown here as a contrast.
    pts_a, pts_b, true = room_pair(0.9, -0.6, 55.0)
    tight = correlative_match(pts_b, pts_a, None, CorrelativeOptions())
    trans, _ = pose_error(tight.transform, true)
    assert trans > 0.3
    wide = CorrelativeOptions(prior_sigma_xy_m=3.0, prior_sigma_theta_rad=1.5)  # the SLAM's
    found = correlative_match(pts_b, pts_a, None, wide)
    trans, rot = pose_error(found.transform, true)
    assert trans <= 0.05 + 1e-9 and rot <= wide.angular_step_rad + 1e-9


def test_correlative_score_is_the_mean_likelihood() -> None:
    pts_a, pts_b, _ = room_pair(0.9, -0.6, 55.0)
    opts = CorrelativeOptions(prior_sigma_xy_m=3.0, prior_sigma_theta_rad=1.5)
    result = correlative_match(pts_b, pts_a, None, opts)
    src = pts_b[np.linspace(0, len(pts_b) - 1, opts.max_points).astype(int)]
    reach = float(np.linalg.norm(src, axis=1).max())
    grid = LikelihoodGrid(
        pts_a, opts, margin_m=opts.window_xy_m, extra_extent=np.array([[-reach] * 2, [reach] * 2])
    )
    # measured: score 0.698, mean likelihood at the returned pose 0.914
    assert result.score == pytest.approx(grid.score(se2.transform_points(result.transform, src)))


def _corner() -> FloatArray:
    """An L-shaped corner: a 1 m leg along x and a 0.6 m leg along y, 2.5 cm spacing."""
    a = np.linspace(0.0, 1.0, 41)
    b = np.linspace(0.025, 0.6, 24)
    leg_x = np.column_stack([a, np.zeros_like(a)])
    leg_y = np.column_stack([np.zeros_like(b), b])
    return np.vstack([leg_x, leg_y])


def test_correlative_prior_picks_the_nearest_of_two_equal_solutions() -> None:
    source = _corner()
    target = np.vstack([source, source + [0.0, 2.0]])  # two identical corners 2 m apart
    solutions = [np.array([0.0, 0.0, 0.0]), np.array([0.0, 2.0, 0.0])]
    opts = CorrelativeOptions()
    for guess, nearest in (([0.1, 0.7, 0.05], 0), ([-0.1, 1.3, -0.05], 1)):
        result = correlative_match(source, target, guess, opts)
        err = np.abs(result.transform - solutions[nearest])
        assert np.all(err[:2] <= opts.resolution_m + 1e-9)
        assert err[2] <= opts.angular_step_rad + 1e-9
    # without the prior the two copies fit equally well (a tie that search order breaks), so the
    # prior is what made the nearest one win above
    grid = LikelihoodGrid(target, NO_PRIOR, 3.0)
    at = [grid.score(se2.transform_points(sol, source)) for sol in solutions]
    assert abs(at[0] - at[1]) < 1e-6


def test_correlative_bad_arguments() -> None:
    with pytest.raises(RegistrationError, match="resolution_m"):
        CorrelativeOptions(resolution_m=0.0)
    with pytest.raises(RegistrationError, match="coarse_factor"):
        CorrelativeOptions(coarse_factor=0)
    with pytest.raises(RegistrationError, match=">= 3 source points"):
        correlative_match(np.zeros((2, 2)), _corner())
    with pytest.raises(RegistrationError, match="non-empty target"):
        correlative_match(_corner(), np.full((3, 2), np.nan))


def test_correlative_points_beyond_the_target_score_zero() -> None:
    # half of the source lies 6 m beyond a grid built around the target only (as the SLAM builds
    # it): in no window pose can those points reach a target point, so they add nothing to any
    # candidate's score (the score halves) and cannot pull the optimum away from the true pose.
    # Before the fix they were clipped onto the grid's border band and sampled likelihood there.
    corner = _corner()
    source = np.vstack([corner, corner + [6.0, 6.0]])
    true = se2.pose(0.2, -0.1, np.deg2rad(5.0))
    opts = CorrelativeOptions(
        window_xy_m=0.5, prior_sigma_xy_m=None, prior_sigma_theta_rad=None, max_points=1000
    )
    grid = LikelihoodGrid(corner, opts, opts.window_xy_m)
    full = correlative_match(se2.transform_points(se2.inverse(true), source), grid, None, opts)
    only = correlative_match(se2.transform_points(se2.inverse(true), corner), grid, None, opts)
    assert np.hypot(*(full.transform - true)[:2]) <= 0.05 + 1e-9
    assert abs(full.transform[2] - true[2]) <= opts.angular_step_rad + 1e-9
    assert abs(full.score - 0.5 * only.score) < 0.02


@pytest.mark.parametrize("sigma", [0.03, 0.08, 0.25])
def test_likelihood_grid_band_equals_the_transform_over_the_whole_grid(sigma: float) -> None:
    # the grid computes the distance transform only near the target (the float32 field is exactly
    # 0 beyond 14.4 sigma); it must equal the transform over the whole padded grid, bit for bit
    from scipy import ndimage

    rng = np.random.default_rng(4)
    pts = np.vstack([rng.normal(0.0, 2.0, (300, 2)), rng.uniform(-8.0, 8.0, (50, 2))])
    opts = CorrelativeOptions(sigma_m=sigma, coarse_factor=4)
    grid = LikelihoodGrid(pts, opts, margin_m=2.0)
    occ = np.ones(tuple(grid.shape), dtype=bool)
    cells = np.floor((pts - grid.origin) / opts.resolution_m).astype(int)
    occ[cells[:, 0], cells[:, 1]] = False
    dist = ndimage.distance_transform_edt(occ) * opts.resolution_m
    fine = np.exp(-0.5 * (dist / sigma) ** 2).astype(np.float32)
    coarse = ndimage.maximum_filter(fine, size=4, origin=-2, mode="constant")
    assert fine.max() == 1.0 and (fine == 0).any()  # the padding really is zero somewhere
    np.testing.assert_array_equal(grid.fine, fine)
    np.testing.assert_array_equal(grid.coarse, coarse)


@pytest.mark.parametrize("seed", range(8))
def test_likelihood_grid_kernels_equal_scipy_bit_for_bit(seed: int) -> None:
    # the compiled field (squared distances by two separable passes, the field read from a table)
    # and the doubling block maximum give scipy's distance transform and maximum filter over the
    # whole grid, bit for bit: walls, a lone point, a dense blob, points on one row or column,
    # several resolutions, field widths and coarse factors (1 and non-powers of two included)
    from scipy import ndimage

    rng = np.random.default_rng(100 + seed)
    res = [0.05, 0.03, 0.1, 0.02][seed % 4]
    sigma = [0.08, 0.03, 0.2, 0.5][(seed // 2) % 4]
    factor = [8, 1, 3, 5, 2, 7, 4, 10][seed]
    kind = seed % 4
    if kind == 0:  # walls
        ends = rng.uniform(-6.0, 6.0, (12, 2, 2))
        t = rng.uniform(0.0, 1.0, (12, 80, 1))
        pts = (ends[:, None, 0] + t * (ends[:, None, 1] - ends[:, None, 0])).reshape(-1, 2)
    elif kind == 1:  # one point
        pts = rng.uniform(-1.0, 1.0, (1, 2))
    elif kind == 2:  # a dense blob and a few far points
        pts = np.vstack([rng.normal(0.0, 0.1, (400, 2)), rng.uniform(-5.0, 5.0, (5, 2))])
    else:  # one row and one column of cells
        pts = np.vstack(
            [np.c_[np.linspace(-3, 3, 50), np.zeros(50)], np.c_[np.zeros(9), np.r_[:9]]]
        )
    opts = CorrelativeOptions(sigma_m=sigma, resolution_m=res, coarse_factor=factor)
    grid = LikelihoodGrid(pts, opts, margin_m=float(rng.uniform(0.2, 2.0)))
    occ = np.ones(tuple(grid.shape), dtype=bool)
    cells = np.floor((pts - grid.origin) / res).astype(int)
    occ[cells[:, 0], cells[:, 1]] = False
    dist = ndimage.distance_transform_edt(occ) * res
    fine = np.exp(-0.5 * (dist / sigma) ** 2).astype(np.float32)
    coarse = ndimage.maximum_filter(fine, size=factor, origin=-(factor // 2), mode="constant")
    assert fine.tobytes() == grid.fine.tobytes()
    assert coarse.tobytes() == grid.coarse.tobytes()


def test_block_max_equals_maximum_filter() -> None:
    from scipy import ndimage

    from adaptive_slam.icp2d.correlative import _block_max

    rng = np.random.default_rng(6)
    for size in range(1, 13):
        for shape in [(1, 1), (3, 17), (17, 3), (25, 30)]:
            values = (rng.random(shape) * (rng.random(shape) < 0.3)).astype(np.float32)
            expected = ndimage.maximum_filter(
                values, size=size, origin=-(size // 2), mode="constant"
            )
            assert _block_max(_block_max(values, size, 0), size, 1).tobytes() == expected.tobytes()


def test_gather_kernel_equals_take() -> None:
    from adaptive_slam.icp2d._grid_kernels import gather

    rng = np.random.default_rng(7)
    values = rng.random(5000).astype(np.float32)
    base = rng.integers(100, 4000, (6, 40))
    offsets = rng.integers(-100, 900, (6, 9))
    expected = np.take(values, base[:, None, :] + offsets[:, :, None])
    assert gather(values, base, offsets).tobytes() == expected.tobytes()
    rows = np.broadcast_to(offsets[0], (6, 9))  # the coarse search's one offset row for all
    assert (
        gather(values, base, rows).tobytes()
        == np.take(values, base[:, None, :] + rows[:, :, None]).tobytes()
    )


def test_icp_kernels_equal_the_numpy_expressions_bit_for_bit() -> None:
    # the compiled moved points and Huber rows of the point-to-plane step are numpy's values
    from adaptive_slam.icp2d import _icp_kernels
    from adaptive_slam.icp2d.matchers import _robust_weights, _transform

    rng = np.random.default_rng(9)
    for scale in (1e-6, 1.0, 30.0):
        src = rng.normal(0.0, scale, (257, 2))
        x = np.array([rng.normal(), rng.normal(), rng.uniform(-np.pi, np.pi)])
        moved = _icp_kernels.transform(
            float(np.cos(x[2])),
            float(np.sin(x[2])),
            float(x[0]),
            float(x[1]),
            src[:, 0].copy(),
            src[:, 1].copy(),
        )
        assert moved.tobytes() == _transform(x, src[:, 0].copy(), src[:, 1].copy()).tobytes()
        p = moved + rng.normal(0.0, 0.05 * scale, moved.shape)
        angle = rng.uniform(-np.pi, np.pi, len(p))
        n = np.c_[np.cos(angle), np.sin(angle)]
        d = moved - p
        res = np.abs(np.einsum("ij,ij->i", d, n))
        res[:3] = [0.0, 1e-12, 1e-13]  # at and below the weights' floor
        jac, jw, r = _icp_kernels.p2pl_huber_rows(moved, d, n, res, 0.1, float(x[0]), float(x[1]))
        w = _robust_weights(res, "huber", 0.1)
        assert w is not None
        a, b = x[1] - moved[:, 1], moved[:, 0] - x[0]
        expected = np.column_stack([n[:, 0], n[:, 1], n[:, 0] * a + n[:, 1] * b])
        assert jac.tobytes() == expected.tobytes()
        assert jw.tobytes() == (expected * w[:, None]).tobytes()
        assert r.tobytes() == (n[:, 0] * d[:, 0] + n[:, 1] * d[:, 1]).tobytes()


@pytest.mark.parametrize("variant", VARIANTS)
def test_register_final_nearest_is_the_query_at_the_transform(variant: str) -> None:
    # the last iteration's nearest-neighbour query, returned with the result when it was made
    # at the returned transform, is bit for bit the query a caller would make there
    rng = np.random.default_rng(8)
    xs = np.linspace(-3.0, 3.0, 120)
    target = np.vstack([np.c_[xs, np.full_like(xs, 2.0)], np.c_[np.full_like(xs, 3.0), xs]])
    source = se2.transform_points(se2.inverse(se2.pose(0.1, -0.05, 0.03)), target)
    source = source + rng.normal(0.0, 0.005, source.shape)
    tgt = TargetCloud(target)
    result = register(source, tgt, np.zeros(3), variant=variant, max_correspondence_distance_m=0.5)
    assert result.success and result.final_nearest is not None
    dist, idx = tgt.nearest(se2.transform_points(result.transform, source))
    assert result.final_nearest[0].tobytes() == dist.tobytes()
    assert np.array_equal(result.final_nearest[1], idx)
    with_nan = np.vstack([source, [[np.nan, 0.0]]])  # a dropped point: no query per input point
    assert register(with_nan, tgt, np.zeros(3), variant=variant).final_nearest is None


def test_correlative_search_equals_brute_force_over_the_window() -> None:
    # the branch-and-bound (a sorted head of the coarse bounds, then the rest above the best)
    # finds the best fine score of every window pose, here in a repetitive scene (a comb of
    # posts) where many coarse candidates are near-equal and the head is used up
    from adaptive_slam.icp2d import correlative as cm

    posts = np.array([[x, y] for x in np.arange(0.0, 6.0, 0.5) for y in (-1.0, 1.0)])
    ring = np.linspace(0, 2 * np.pi, 12, endpoint=False)
    target = np.vstack([p + 0.1 * np.c_[np.cos(ring), np.sin(ring)] for p in posts])
    rng = np.random.default_rng(5)
    source = se2.transform_points(se2.pose(-0.3, 0.05, 0.02), target[rng.permutation(len(target))])
    opts = CorrelativeOptions(
        window_xy_m=0.8, window_theta_rad=0.1, prior_sigma_xy_m=None, prior_sigma_theta_rad=None
    )
    calls = []
    head = cm._descending_head
    try:
        cm._descending_head = lambda v, k: calls.append(1) or head(v, 2)  # a tiny head
        result = correlative_match(source, target, np.zeros(3), opts)
    finally:
        cm._descending_head = head
    # the two head candidates did not settle it: the search went on past the head
    assert calls and result.n_evaluated > 2 * opts.coarse_factor**2
    src = source[np.linspace(0, len(source) - 1, opts.max_points).astype(int)]
    reach = float(np.linalg.norm(src, axis=1).max())
    grid = LikelihoodGrid(
        target, opts, margin_m=opts.window_xy_m, extra_extent=np.array([[-reach] * 2, [reach] * 2])
    )
    n_rot = int(np.floor(opts.window_theta_rad / opts.angular_step_rad))
    n_lin = int(np.ceil(opts.window_xy_m / opts.resolution_m))
    steps = np.arange(-n_lin, n_lin + 1) * opts.resolution_m
    best = max(
        grid.score(se2.transform_points(se2.pose(dx, dy, k * opts.angular_step_rad), src))
        for k in range(-n_rot, n_rot + 1)
        for dx in steps
        for dy in steps
    )
    assert result.score == pytest.approx(best, abs=1e-6)


def periodic_corridor(period: float = 1.0) -> FloatArray:
    """Two walls 1 m either side of the x axis, the upper one with a 0.4 m door every
    ``period`` metres: a corridor that fits as well a period ahead or behind."""
    xs = np.arange(-10.0, 10.0, 0.05)
    walls = np.vstack([np.c_[xs, np.ones_like(xs)], np.c_[xs, -np.ones_like(xs)]])
    door = (np.abs(np.mod(walls[:, 0], period) - 0.5 * period) < 0.2) & (walls[:, 1] > 0)
    return walls[~door]


def test_correlative_exclusion_returns_the_next_distinct_peak() -> None:
    target = periodic_corridor(2.0)
    source = target[np.abs(target[:, 0]) < 4.0]
    opts = CorrelativeOptions(window_xy_m=2.5, prior_sigma_xy_m=None, prior_sigma_theta_rad=None)
    found: list[FloatArray] = []
    for _ in range(3):
        r = correlative_match(source, target, np.zeros(3), opts, exclude=found or None)
        assert r.score == pytest.approx(1.0, abs=1e-6)
        found.append(r.transform)
    # the three equal fits, the true one and a period either side, each found once
    xs = sorted(round(float(x[0]), 6) for x in found)
    assert xs == [-2.0, 0.0, 2.0]
    np.testing.assert_allclose(np.array(found)[:, 1:], 0.0, atol=1e-9)
    # a fourth search finds only worse poses, at least the exclusion radius from all three
    fourth = correlative_match(source, target, np.zeros(3), opts, exclude=found)
    assert fourth.score < 0.99
    gaps = [
        np.hypot(*(fourth.transform[:2] - f[:2])) >= 0.5 or abs(fourth.transform[2] - f[2]) >= 0.1
        for f in found
    ]
    assert all(gaps)
    # with the whole window excluded nothing is left: the initial guess with score 0
    none = correlative_match(
        source,
        target,
        np.zeros(3),
        opts,
        exclude=[np.zeros(3)],
        exclude_xy_m=5.0,
        exclude_theta_rad=4.0,
    )
    assert none.score == 0.0 and np.array_equal(none.transform, np.zeros(3))
