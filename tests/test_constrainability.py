"""The constrainability score (racing paper, section II-A): a hand-computed case, the identity
diag(H) = C^tot, degenerate scenes (flat ground, corridor) against a closed room, and the
scan-to-map correspondences that feed it."""

from __future__ import annotations

import numpy as np
import pytest
from pykdtree.kdtree import KDTree as PyKDTree
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from adaptive_slam.geometry import se3
from adaptive_slam.lidar import (
    ScoreInputs,
    constrainability_diagonal,
    constrainability_score,
    correspondences_for_score,
    hessian_eigenvalues,
    normal_matrix,
    score_from_diagonal,
)

EMPTY = np.zeros((0, 3))

# ---------------------------------------------------------------------------------------------
# scene generators: points on surfaces in the sensor frame with exact normals; the sensor is at
# the origin, 1 m above the floor (z = −1)


def ground(n: int, radius: float = 40.0, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Area-uniform points of the floor z = −1 within ``radius`` (but beyond 1 m)."""
    rng = np.random.default_rng(seed)
    r = np.sqrt(rng.uniform(1.0, radius**2, n))
    a = rng.uniform(-np.pi, np.pi, n)
    pts = np.column_stack([r * np.cos(a), r * np.sin(a), np.full(n, -1.0)])
    return pts, np.tile([0.0, 0.0, 1.0], (n, 1))


def rectangle(
    n: int, axis: int, value: float, lo: tuple[float, float], hi: tuple[float, float], seed: int
) -> tuple[np.ndarray, np.ndarray]:
    """``n`` uniform points of the axis-aligned rectangle ``x[axis] = value``, the other two
    coordinates in [lo, hi]; normals along ``axis`` pointing to the sensor."""
    rng = np.random.default_rng(seed)
    other = rng.uniform(lo, hi, (n, 2))
    pts = np.insert(other, axis, value, axis=1)
    nrm = np.zeros((n, 3))
    nrm[:, axis] = -np.sign(value)
    return pts, nrm


def stack(*parts: tuple[np.ndarray, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    return np.vstack([p for p, _ in parts]), np.vstack([n for _, n in parts])


def corridor() -> tuple[np.ndarray, np.ndarray]:
    """Walls y = ±3 (x in ±50 m, z from the floor to 2 m) and the floor between them."""
    return stack(
        rectangle(3000, 1, 3.0, (-50, -1), (50, 2), seed=1),
        rectangle(3000, 1, -3.0, (-50, -1), (50, 2), seed=2),
        rectangle(3000, 2, -1.0, (-50, -3), (50, 3), seed=3),
    )


def box_room() -> tuple[np.ndarray, np.ndarray]:
    """A closed 10 × 8 × 3 m room around the sensor, points per surface ∝ its area."""
    d = 20  # points per m²
    return stack(
        rectangle(8 * 3 * d, 0, 5.0, (-4, -1), (4, 2), seed=4),
        rectangle(8 * 3 * d, 0, -5.0, (-4, -1), (4, 2), seed=5),
        rectangle(10 * 3 * d, 1, 4.0, (-5, -1), (5, 2), seed=6),
        rectangle(10 * 3 * d, 1, -4.0, (-5, -1), (5, 2), seed=7),
        rectangle(10 * 8 * d, 2, -1.0, (-5, -4), (5, 4), seed=8),
        rectangle(10 * 8 * d, 2, 2.0, (-5, -4), (5, 4), seed=9),
    )


# ---------------------------------------------------------------------------------------------
# the formula


def test_hand_computed_case() -> None:
    plane_p = np.array([[1.0, 0.0, 0.0], [0.0, 2.0, 0.0]])
    plane_n = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    point_p = np.array([[1.0, 2.0, 3.0]])
    # plane 1: p × n = (1,0,0) × (0,1,0) = (0, 0, 1) -> squares (0, 0, 1); n ⊙ n = (0, 1, 0)
    # plane 2: p × n = (0,2,0) × (0,0,1) = (2, 0, 0) -> squares (4, 0, 0); n ⊙ n = (0, 0, 1)
    # point:   p ⊙ p = (1, 4, 9) -> (11ᵀ − I)(p ⊙ p) = (4 + 9, 1 + 9, 1 + 4) = (13, 10, 5);
    #          translation (1, 1, 1)
    c_rot = np.array([0 + 4 + 13, 0 + 0 + 10, 1 + 0 + 5], dtype=float)  # (17, 10, 6)
    c_t = np.array([0 + 0 + 1, 1 + 0 + 1, 0 + 1 + 1], dtype=float)  # (1, 2, 2)
    C = constrainability_diagonal(plane_p, plane_n, point_p)
    np.testing.assert_allclose(C, np.r_[c_rot, c_t], rtol=0, atol=1e-12)
    score = constrainability_score(plane_p, plane_n, point_p)
    # ‖C^θ‖∞ = 17, ‖C^t‖∞ = 2
    np.testing.assert_allclose(score, [1.0, 10 / 17, 6 / 17, 0.5, 1.0, 1.0], rtol=0, atol=1e-12)
    assert score.dtype == np.float64 and score.shape == (6,)


def test_diagonal_of_the_normal_matrix_is_the_score_diagonal() -> None:
    rng = np.random.default_rng(0)
    p_pl = rng.normal(scale=10.0, size=(200, 3))
    n_pl = rng.normal(size=(200, 3))
    n_pl /= np.linalg.norm(n_pl, axis=1, keepdims=True)
    p_pp = rng.normal(scale=10.0, size=(50, 3))
    H = normal_matrix(p_pl, n_pl, p_pp)
    assert H.shape == (6, 6)
    np.testing.assert_allclose(H, H.T, atol=1e-9)
    np.testing.assert_allclose(np.diag(H), constrainability_diagonal(p_pl, n_pl, p_pp), rtol=1e-12)
    # the Jacobians are eq. 1's: H is what a loop over J_iᵀ J_i gives
    H_loop = np.zeros((6, 6))
    for p, n in zip(p_pl, n_pl, strict=True):
        skew = np.array([[0, -p[2], p[1]], [p[2], 0, -p[0]], [-p[1], p[0], 0]])
        j = n @ np.hstack([-skew, np.eye(3)])
        H_loop += np.outer(j, j)
    for p in p_pp:
        skew = np.array([[0, -p[2], p[1]], [p[2], 0, -p[0]], [-p[1], p[0], 0]])
        j = np.hstack([-skew, np.eye(3)])
        H_loop += j.T @ j
    np.testing.assert_allclose(H, H_loop, rtol=1e-12, atol=1e-9)
    eig = hessian_eigenvalues(p_pl, n_pl, p_pp)
    np.testing.assert_allclose(eig, np.linalg.eigvalsh(H_loop), rtol=1e-9)
    assert np.all(np.diff(eig) >= 0)


def test_compiled_score_from_nearest_equals_the_formula_on_the_same_pairs() -> None:
    # the pipeline's one-pass kernel against constrainability_score on pairs formed by hand:
    # beyond-distance points unmatched, edge points and invalid map normals point-to-point
    from adaptive_slam.lidar.constrainability import score_from_nearest_unchecked

    rng = np.random.default_rng(3)
    n, m = 400, 900
    pts = rng.normal(scale=15.0, size=(n, 3))
    normals = rng.normal(size=(m, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    normal_ok = rng.random(m) > 0.2
    normals[~normal_ok] = 0.0
    nearest = rng.integers(0, m, n).astype(np.uint64)
    sq = rng.uniform(0.0, 4.0, n)
    is_edge = rng.random(n) < 0.3
    R = Rotation.from_rotvec([0.3, -0.2, 1.1]).as_matrix()
    c, diag, plane, point = score_from_nearest_unchecked(
        pts, is_edge, R, sq, nearest, 2.25, normals, normal_ok
    )
    j = nearest.astype(np.int64)
    ok = sq <= 2.25
    want_plane = ok & normal_ok[j] & ~is_edge
    np.testing.assert_array_equal(plane, want_plane)
    np.testing.assert_array_equal(point, ok & ~want_plane)
    args = (pts[want_plane], normals[j[want_plane]] @ R, pts[point])
    np.testing.assert_allclose(diag, constrainability_diagonal(*args), rtol=1e-12)
    np.testing.assert_allclose(c, constrainability_score(*args), atol=1e-12)
    # nothing matched: all zero, as constrainability_score of no pairs
    c0, d0, p0, q0 = score_from_nearest_unchecked(
        pts, is_edge, R, sq + 10.0, nearest, 2.25, normals, normal_ok
    )
    assert not (c0.any() or d0.any() or p0.any() or q0.any())


def test_empty_and_zero_block_cases() -> None:
    np.testing.assert_array_equal(constrainability_score(EMPTY, EMPTY, EMPTY), np.zeros(6))
    np.testing.assert_array_equal(constrainability_score([], [], []), np.zeros(6))
    np.testing.assert_array_equal(normal_matrix(EMPTY, EMPTY, EMPTY), np.zeros((6, 6)))
    # one point-to-point pair at the sensor origin: no lever arm, so no rotation constraint
    np.testing.assert_array_equal(
        constrainability_score(EMPTY, EMPTY, np.zeros((1, 3))), [0, 0, 0, 1, 1, 1]
    )
    np.testing.assert_array_equal(score_from_diagonal(np.zeros(6)), np.zeros(6))


def test_invariances() -> None:
    pts, nrm = box_room()
    c = constrainability_score(pts, nrm, pts[:100])
    # scale-invariant (eq. 3's purpose), and blind to normal signs and correspondence order
    np.testing.assert_allclose(constrainability_score(3 * pts, nrm, 3 * pts[:100]), c, atol=1e-12)
    np.testing.assert_allclose(constrainability_score(pts, -nrm, pts[:100]), c, atol=1e-12)
    perm = np.random.default_rng(1).permutation(len(pts))
    np.testing.assert_allclose(constrainability_score(pts[perm], nrm[perm], pts[:100]), c)


@pytest.mark.parametrize(
    ("args", "name"),
    [
        ((np.zeros((3, 2)), np.zeros((3, 3)), EMPTY), "plane_points"),
        ((np.zeros((3, 3)), np.zeros((2, 3)), EMPTY), "plane_normals"),
        ((EMPTY, EMPTY, np.zeros(3)), "point_points"),
        ((np.full((1, 3), np.nan), np.ones((1, 3)), EMPTY), "plane_points"),
    ],
)
def test_bad_shapes_name_the_argument(args: tuple[np.ndarray, ...], name: str) -> None:
    for fn in (constrainability_score, constrainability_diagonal, normal_matrix):
        with pytest.raises(ValueError, match=name):
            fn(*args)


# ---------------------------------------------------------------------------------------------
# degenerate scenes


def test_flat_ground_leaves_x_y_and_yaw_unconstrained() -> None:
    pts, nrm = ground(5000)
    c = constrainability_score(pts, nrm, EMPTY)
    # p × n = (y, −x, 0) for n = (0, 0, 1): roll and pitch from Σy², Σx², yaw nothing;
    # n ⊙ n = (0, 0, 1): only z translation
    assert c[2] < 0.1 and c[3] < 0.1 and c[4] < 0.1  # yaw, t_x, t_y
    np.testing.assert_array_equal(c[[2, 3, 4]], 0.0)
    assert c[5] == 1.0
    assert max(c[0], c[1]) == 1.0 and min(c[0], c[1]) > 0.9  # roll ≈ pitch by symmetry
    eig = hessian_eigenvalues(pts, nrm, EMPTY)
    assert np.all(eig[:3] < 1e-9 * eig[-1])  # a 3-D null space: t_x, t_y, yaw
    assert eig[3] > 1e-3 * eig[-1]


def test_flat_ground_with_point_to_point_pairs() -> None:
    # every point-to-point pair adds exactly 1 to each translation entry whatever the geometry,
    # so mixing M of them into N ground planes lifts c^t_x = c^t_y to M / (N + M) and yaw with
    # their Σ(x² + y²): the diagonal then calls the ground constrained in x, y and yaw
    pts, nrm = ground(4000, seed=0)
    p2p, _ = ground(1000, seed=1)
    c = constrainability_score(pts, nrm, p2p)
    np.testing.assert_allclose(c[3:], [1000 / 5000, 1000 / 5000, 1.0], atol=1e-12)
    assert c[2] > 0.1
    assert hessian_eigenvalues(pts, nrm, p2p)[0] > 1.0  # no longer singular


def test_corridor_leaves_the_along_axis_translation_unconstrained() -> None:
    pts, nrm = corridor()
    c = constrainability_score(pts, nrm, EMPTY)
    assert c[3] < 0.1  # t_x, along the corridor
    assert c[3] == 0.0
    assert np.all(c[[1, 2, 4, 5]] > 0.2)  # pitch, yaw and the cross-axis translations
    # roll is constrained (H has one null direction, below) but scores low: the ∞-norm compares
    # its Σ_wall z² + Σ_floor y² ≈ 6000·1 + 3000·3 with yaw's Σ_wall x² ≈ 6000·50²/3, so in a
    # long scene the short lever arms read as weak — a property of eq. 3, not a degeneracy
    np.testing.assert_allclose(c[0], 15000 / 5e6, rtol=0.1)
    np.testing.assert_allclose(c[4:], [1.0, 0.5])  # 6000 wall normals along y, 3000 floor along z
    H = normal_matrix(pts, nrm, EMPTY)
    eig = np.linalg.eigvalsh(H)
    assert eig[0] < 1e-9 * eig[-1] and eig[1] > 1e-4 * eig[-1]  # one null direction
    np.testing.assert_allclose(H @ np.eye(6)[3], 0.0, atol=1e-9)  # … which is t_x


def test_closed_room_constrains_every_axis() -> None:
    pts, nrm = box_room()
    c = constrainability_score(pts, nrm, EMPTY)
    assert np.all(c >= 0.2), c
    # translation counts ∝ areas: x walls 48 m², y walls 60 m², floor + ceiling 160 m²
    np.testing.assert_allclose(c[3:], [48 / 160, 60 / 160, 1.0], atol=1e-12)
    eig = hessian_eigenvalues(pts, nrm, EMPTY)
    assert eig[0] > 1e-3 * eig[-1]


# ---------------------------------------------------------------------------------------------
# correspondences at the initial guess


def random_scan(n: int = 500, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A scan on a 1 m lattice (so nearest neighbours are unambiguous) with random unit normals."""
    rng = np.random.default_rng(seed)
    cells = rng.choice(20 * 20 * 5, size=n, replace=False)
    pts = np.column_stack(np.unravel_index(cells, (20, 20, 5))).astype(float) - [10, 10, 2]
    nrm = rng.normal(size=(n, 3))
    return pts, nrm / np.linalg.norm(nrm, axis=1, keepdims=True)


def test_identity_pose_matches_every_point() -> None:
    pts, nrm = random_scan()
    inputs = correspondences_for_score(pts, pts, nrm, np.eye(4), 0.5)
    assert isinstance(inputs, ScoreInputs)
    assert inputs.n_plane == len(pts) and inputs.n_point == 0 and inputs.n_matched == len(pts)
    np.testing.assert_array_equal(inputs.plane_points, pts)
    np.testing.assert_allclose(inputs.plane_normals, nrm, atol=1e-12)
    np.testing.assert_allclose(inputs.score(), constrainability_score(pts, nrm, EMPTY))
    plane_p, plane_n, point_p = inputs  # unpacks as the three arrays the score takes
    assert point_p.shape == (0, 3)


def test_far_pose_matches_nothing() -> None:
    pts, nrm = random_scan()
    far = se3.make_pose(np.eye(3), [1000.0, 0.0, 0.0])
    inputs = correspondences_for_score(pts, pts, nrm, far, 2.0)
    assert inputs.n_matched == 0
    np.testing.assert_array_equal(inputs.score(), np.zeros(6))


def test_distance_bound() -> None:
    pts, nrm = random_scan()
    shifted = pts + [0.0, 0.0, 0.3]  # every map point 0.3 m from its scan point, lattice 1 m
    assert correspondences_for_score(shifted, pts, nrm, np.eye(4), 0.2).n_matched == 0
    assert correspondences_for_score(shifted, pts, nrm, np.eye(4), 0.4).n_matched == len(pts)


@pytest.mark.parametrize("tree", ["none", "ckdtree", "pykdtree"])
def test_points_stay_in_the_sensor_frame_and_normals_are_rotated(tree: str) -> None:
    pts_s, nrm_s = random_scan(seed=2)
    rot = Rotation.from_euler("ZYX", [0.7, -0.2, 0.1]).as_matrix()
    pose = se3.make_pose(rot, [30.0, -5.0, 2.0])
    map_pts = se3.transform_points(pose, pts_s)
    map_nrm = nrm_s @ rot.T  # n_w = R n_s
    kdtree = {"none": None, "ckdtree": cKDTree(map_pts), "pykdtree": PyKDTree(map_pts)}[tree]
    inputs = correspondences_for_score(pts_s, map_pts, map_nrm, pose, 0.3, kdtree)
    assert inputs.n_plane == len(pts_s)
    np.testing.assert_allclose(inputs.plane_points, pts_s, atol=1e-12)
    np.testing.assert_allclose(inputs.plane_normals, nrm_s, atol=1e-12)  # Rᵀ n_w


def test_split_rules() -> None:
    pts, nrm = random_scan()
    n = len(pts)
    nrm_bad = nrm.copy()
    nrm_bad[0] = np.nan  # not finite
    nrm_bad[1] = 0.0  # the "no normal" convention of some maps
    nrm_bad[2] *= 1.5  # not unit
    planar = np.ones(n, dtype=bool)
    planar[3:5] = False
    edge = np.zeros(n, dtype=bool)
    edge[5:8] = True
    inputs = correspondences_for_score(
        pts, pts, nrm_bad, np.eye(4), 0.5, map_planar=planar, source_is_edge=edge
    )
    assert inputs.n_point == 8 and inputs.n_plane == n - 8
    np.testing.assert_array_equal(inputs.point_points, pts[:8])
    np.testing.assert_array_equal(inputs.plane_points, pts[8:])
    # no normals at all: every pair is point-to-point
    no_normals = correspondences_for_score(pts, pts, None, np.eye(4), 0.5)
    assert no_normals.n_point == n and no_normals.n_plane == 0


def test_non_finite_scan_points_are_dropped() -> None:
    pts, nrm = random_scan()
    scan = pts.copy()
    scan[:10] = np.nan
    assert correspondences_for_score(scan, pts, nrm, np.eye(4), 0.5).n_matched == len(pts) - 10


def test_bad_correspondence_arguments() -> None:
    pts, nrm = random_scan()
    with pytest.raises(ValueError, match="points_sensor"):
        correspondences_for_score(pts[:, :2], pts, nrm, np.eye(4), 0.5)
    with pytest.raises(ValueError, match="map_normals_world"):
        correspondences_for_score(pts, pts, nrm[:-1], np.eye(4), 0.5)
    with pytest.raises(ValueError, match="pose"):
        correspondences_for_score(pts, pts, nrm, np.eye(3), 0.5)
    with pytest.raises(ValueError, match="max_distance_m"):
        correspondences_for_score(pts, pts, nrm, np.eye(4), 0.0)
    with pytest.raises(ValueError, match="map_planar"):
        correspondences_for_score(pts, pts, nrm, np.eye(4), 0.5, map_planar=np.ones(3, bool))
    with pytest.raises(ValueError, match="source_is_edge"):
        correspondences_for_score(pts, pts, nrm, np.eye(4), 0.5, source_is_edge=np.ones(3, bool))
    with pytest.raises(ValueError, match="kdtree"):
        correspondences_for_score(pts, pts, nrm, np.eye(4), 0.5, cKDTree(pts[:10]))
