"""Tests of the trajectory metrics: the Kümmerle relations metric, and ATE / RPE through evo."""

from __future__ import annotations

import logging
import math

import numpy as np
import pytest
from evo.core import metrics as evo_metrics
from evo.core import sync as evo_sync
from evo.core.trajectory import PoseTrajectory3D

from adaptive_slam.errors import AdaptiveSlamError
from adaptive_slam.geometry import se2
from adaptive_slam.geometry.trajectory import Trajectory2D
from adaptive_slam.metrics import (
    RelationArrays,
    RelationsResult,
    ate,
    relations_from_trajectory,
    relations_metric,
    relations_metric_from,
    rpe,
)

DEG = math.pi / 180.0


# ---------------------------------------------------------------------------------------------
# (a) relations metric, hand-computed
# ---------------------------------------------------------------------------------------------


def _hand_estimate() -> Trajectory2D:
    # x0 = (0, 0, 0) at t=0; x1 = (1.1, 0.05, 2°) at t=1, so x0⁻¹ ⊕ x1 = (1.1, 0.05, 2°);
    # x2 = x1 ⊕ (0.1, 1.0, 87°) at t=2, so x1⁻¹ ⊕ x2 = (0.1, 1.0, 87°).
    x0 = np.array([0.0, 0.0, 0.0])
    x1 = np.array([1.1, 0.05, 2.0 * DEG])
    x2 = se2.compose(x1, [0.1, 1.0, 87.0 * DEG])
    return Trajectory2D(np.array([0.0, 1.0, 2.0]), np.stack([x0, x1, x2]))


# Relation 1: δ_ref = (1, 0, 0), δ_est = (1.1, 0.05, 2°). δ_ref is the identity rotation, so
#   ε = δ_ref⁻¹ ⊕ δ_est = (0.1, 0.05, 2°): trans = hypot(0.1, 0.05) = 0.111803398875 m, rot = 2°.
# Relation 2: δ_ref = (0, 1, 90°), δ_est = (0.1, 1.0, 87°):
#   ε_xy = R(-90°)·(δ_est.xy − δ_ref.xy) = R(-90°)·(0.1, 0) = (0, −0.1), ε_θ = 87° − 90° = −3°:
#   trans = 0.1 m, rot = 3°.
T1 = np.array([0.0, 1.0, 5.0, 0.0])
T2 = np.array([1.0, 2.0, 6.0, 7.0])  # the last two relations have no pose at t=5, 6 or 7
DELTA = np.array(
    [
        [1.0, 0.0, 0.0],
        [0.0, 1.0, 90.0 * DEG],
        [1.0, 0.0, 0.0],
        [1.0, 0.0, 0.0],
    ]
)
E_T = (math.hypot(0.1, 0.05), 0.1)  # 0.1118034 m, 0.1 m
E_R = (2.0, 3.0)  # degrees


def test_relations_metric_hand_computed() -> None:
    res = relations_metric(_hand_estimate(), T1, T2, DELTA)
    assert isinstance(res, RelationsResult)
    assert res.n_relations == 2
    assert res.n_unmatched == 2
    np.testing.assert_allclose(res.trans_errors_m, E_T, atol=1e-12)
    np.testing.assert_allclose(res.rot_errors_deg, E_R, atol=1e-10)
    np.testing.assert_array_equal(res.matched, [True, True, False, False])
    # mean(0.1118034, 0.1) = 0.1059017; population std = |0.1118034 − 0.1| / 2 = 0.0059017
    assert res.trans_mean_m == pytest.approx(0.10590169943749474, abs=1e-12)
    assert res.trans_std_m == pytest.approx(0.005901699437494742, abs=1e-12)
    # rot: mean(2, 3) = 2.5°, std = 0.5°
    assert res.rot_mean_deg == pytest.approx(2.5, abs=1e-10)
    assert res.rot_std_deg == pytest.approx(0.5, abs=1e-10)
    # squared trans: 0.0125, 0.01 → mean 0.01125 m², std 0.00125 m²
    assert res.trans_sq_mean_m2 == pytest.approx(0.01125, abs=1e-12)
    assert res.trans_sq_std_m2 == pytest.approx(0.00125, abs=1e-12)
    # squared rot: 4, 9 → mean 6.5 deg², std 2.5 deg²
    assert res.rot_sq_mean_deg2 == pytest.approx(6.5, abs=1e-9)
    assert res.rot_sq_std_deg2 == pytest.approx(2.5, abs=1e-9)


def test_relations_to_dict_floats_only() -> None:
    res = relations_metric(_hand_estimate(), T1, T2, DELTA)
    d = res.to_dict()
    assert set(d) == {
        "n_relations",
        "n_unmatched",
        "trans_mean_m",
        "trans_std_m",
        "rot_mean_deg",
        "rot_std_deg",
        "trans_sq_mean_m2",
        "trans_sq_std_m2",
        "rot_sq_mean_deg2",
        "rot_sq_std_deg2",
    }
    assert all(type(v) is float for v in d.values())
    assert d["n_relations"] == 2.0
    assert d["rot_mean_deg"] == pytest.approx(2.5)


def test_relations_metric_accepts_relations_object() -> None:
    res = relations_metric_from(_hand_estimate(), RelationArrays(T1, T2, DELTA))
    assert res.n_relations == 2
    assert res.trans_mean_m == pytest.approx(0.10590169943749474, abs=1e-12)


def test_relations_time_tolerance() -> None:
    est = _hand_estimate()
    t1, t2 = np.array([0.0005]), np.array([1.0])
    delta = DELTA[:1]
    # 0.5 ms off: matches with the default 1 ms tolerance ...
    res = relations_metric(est, t1, t2, delta)
    assert res.n_relations == 1
    assert res.trans_mean_m == pytest.approx(E_T[0], abs=1e-12)
    # ... but not with a 0.1 ms one.
    with pytest.raises(AdaptiveSlamError, match="none of the 1 relations"):
        relations_metric(est, t1, t2, delta, time_tolerance_s=1e-4)


def test_relations_with_both_ends_on_one_pose_are_skipped() -> None:
    # with a tolerance wider than the estimate's spacing, both ends of a short relation can land
    # on the same pose; such a relation is not in the estimate and is counted as unmatched
    est = _hand_estimate()
    t1, t2 = np.array([0.0, 0.95, 0.0]), np.array([1.0, 1.05, 0.1])
    res = relations_metric(est, t1, t2, DELTA[[0, 1, 2]], time_tolerance_s=0.2)
    assert res.n_relations == 1 and res.n_unmatched == 2
    assert res.trans_mean_m == pytest.approx(E_T[0], abs=1e-12)


def test_relations_no_match_raises_with_ranges() -> None:
    with pytest.raises(AdaptiveSlamError) as info:
        relations_metric(_hand_estimate(), T1 + 100.0, T2 + 100.0, DELTA)
    msg = str(info.value)
    assert "none of the 4 relations" in msg
    assert "[100.000000, 107.000000] s" in msg  # relations' time range
    assert "[0.000000, 2.000000] s" in msg  # estimate's time range


def test_relations_bad_input_raises() -> None:
    with pytest.raises(AdaptiveSlamError, match="differ in length"):
        relations_metric(_hand_estimate(), T1, T2[:2], DELTA)
    with pytest.raises(AdaptiveSlamError, match="shape"):
        relations_metric(_hand_estimate(), T1, T2, DELTA[:, :2])
    dup = Trajectory2D(np.zeros(3), np.zeros((3, 3)))
    with pytest.raises(AdaptiveSlamError, match="duplicate timestamps"):
        relations_metric(dup, T1, T2, DELTA)


def test_relations_unsorted_estimate() -> None:
    est = _hand_estimate()
    order = np.array([2, 0, 1])
    shuffled = Trajectory2D(est.timestamps[order], est.poses[order])
    res = relations_metric(shuffled, T1, T2, DELTA)
    np.testing.assert_allclose(res.trans_errors_m, E_T, atol=1e-12)
    np.testing.assert_allclose(res.rot_errors_deg, E_R, atol=1e-10)


# ---------------------------------------------------------------------------------------------
# Circle fixtures for ATE
# ---------------------------------------------------------------------------------------------

RADIUS = 5.0
N_CIRCLE = 40  # divisible by 4: the even and the odd poses each form a uniform 20-gon
D_EVEN, D_ODD = 0.2, -0.1  # radial offsets (m)


def _circle(radius_offsets: np.ndarray | None = None) -> Trajectory2D:
    phi = 2.0 * np.pi * np.arange(N_CIRCLE) / N_CIRCLE
    r = RADIUS + (0.0 if radius_offsets is None else radius_offsets)
    poses = np.column_stack([r * np.cos(phi), r * np.sin(phi), se2.wrap_angle(phi + np.pi / 2)])
    return Trajectory2D(np.linspace(0.0, 0.1 * (N_CIRCLE - 1), N_CIRCLE), poses)


def _radial_offsets() -> np.ndarray:
    d = np.empty(N_CIRCLE)
    d[0::2], d[1::2] = D_EVEN, D_ODD
    return d


def _transform(traj: Trajectory2D, t: np.ndarray) -> Trajectory2D:
    poses = np.stack([se2.compose(t, p) for p in traj.poses])
    return Trajectory2D(traj.timestamps.copy(), poses)


def _to_evo_direct(traj: Trajectory2D) -> PoseTrajectory3D:
    th = traj.poses[:, 2]
    xyz = np.column_stack([traj.poses[:, :2], np.zeros(len(traj))])
    quat = np.column_stack(
        [np.cos(th / 2), np.zeros(len(traj)), np.zeros(len(traj)), np.sin(th / 2)]
    )
    return PoseTrajectory3D(
        positions_xyz=xyz, orientations_quat_wxyz=quat, timestamps=traj.timestamps
    )


# ---------------------------------------------------------------------------------------------
# (b) ATE
# ---------------------------------------------------------------------------------------------


def test_ate_aligned_equals_known_offset() -> None:
    # Estimate = T ⊕ (reference with radial offsets d_i: +0.2 m on even, −0.1 m on odd poses).
    # The offsets have zero mean (each parity is a uniform 20-gon) and the cross-covariance of the
    # offset circle with the reference is isotropic and positive, so Umeyama recovers exactly T⁻¹
    # and the residual per pose is |d_i|: 0.2 and 0.1 m alternately.
    #   rmse = sqrt((0.2² + 0.1²) / 2) = sqrt(0.025) = 0.158113883 m, mean = median = 0.15 m,
    #   std = 0.05 m, max = 0.2 m.
    ref = _circle()
    est = _transform(_circle(_radial_offsets()), np.array([3.0, -2.0, 40.0 * DEG]))
    res = ate(ref, est)
    assert res.n_pairs == N_CIRCLE
    assert res.rmse_m == pytest.approx(math.sqrt(0.025), abs=1e-9)
    assert res.mean_m == pytest.approx(0.15, abs=1e-9)
    assert res.median_m == pytest.approx(0.15, abs=1e-9)
    assert res.std_m == pytest.approx(0.05, abs=1e-9)
    assert res.max_m == pytest.approx(0.2, abs=1e-9)


def test_ate_unaligned_translation_only() -> None:
    # Estimate = reference shifted by (0.3, −0.4): every error is hypot(0.3, 0.4) = 0.5 m.
    ref = _circle()
    est = _transform(ref, np.array([0.3, -0.4, 0.0]))
    res = ate(ref, est, align=False)
    assert res.rmse_m == pytest.approx(0.5, abs=1e-12)
    assert res.mean_m == pytest.approx(0.5, abs=1e-12)
    assert res.std_m == pytest.approx(0.0, abs=1e-12)
    assert res.max_m == pytest.approx(0.5, abs=1e-12)
    assert ate(ref, est, align=True).rmse_m == pytest.approx(0.0, abs=1e-9)


def test_ate_unaligned_rotation_about_origin() -> None:
    # Estimate = Rot(30°) about the circle's centre of the offset circle: pose i sits at
    # (R + d_i)·u(φ_i + 30°) against R·u(φ_i), so by the law of cosines its error is
    #   e_i = sqrt((R + d_i)² + R² − 2 R (R + d_i) cos 30°)
    # with R = 5: e_even (d = 0.2) = 2.647013 m, e_odd (d = −0.1) = 2.564129 m, rmse 2.605900 m.
    alpha = 30.0 * DEG
    ref = _circle()
    est = _transform(_circle(_radial_offsets()), np.array([0.0, 0.0, alpha]))

    def e(d: float) -> float:
        return math.sqrt(
            (RADIUS + d) ** 2 + RADIUS**2 - 2 * RADIUS * (RADIUS + d) * math.cos(alpha)
        )

    e_even, e_odd = e(D_EVEN), e(D_ODD)
    res = ate(ref, est, align=False)
    assert res.rmse_m == pytest.approx(math.sqrt((e_even**2 + e_odd**2) / 2), abs=1e-9)
    assert res.mean_m == pytest.approx((e_even + e_odd) / 2, abs=1e-9)
    assert res.std_m == pytest.approx(abs(e_even - e_odd) / 2, abs=1e-9)
    assert res.max_m == pytest.approx(max(e_even, e_odd), abs=1e-9)
    assert res.rmse_m == pytest.approx(2.605900, abs=1e-6)


@pytest.mark.parametrize("align", [True, False])
def test_ate_matches_evo_directly(align: bool) -> None:
    ref = _circle()
    est = _transform(_circle(_radial_offsets()), np.array([3.0, -2.0, 40.0 * DEG]))
    # Jitter the estimate's timestamps by 3 ms (inside the 10 ms association window) and drop
    # every third pose so that association actually has work to do.
    keep = np.arange(N_CIRCLE) % 3 != 0
    est = Trajectory2D(est.timestamps[keep] + 0.003, est.poses[keep])
    res = ate(ref, est, align=align)

    e_ref, e_est = _to_evo_direct(ref), _to_evo_direct(est)
    e_ref, e_est = evo_sync.associate_trajectories(e_ref, e_est, max_diff=0.01)
    if align:
        e_est.align(e_ref, correct_scale=False)
    ape = evo_metrics.APE(evo_metrics.PoseRelation.translation_part)
    ape.process_data((e_ref, e_est))
    stats = ape.get_all_statistics()
    assert res.n_pairs == int(keep.sum()) == 26
    assert res.rmse_m == pytest.approx(stats["rmse"], abs=1e-12)
    assert res.mean_m == pytest.approx(stats["mean"], abs=1e-12)
    assert res.median_m == pytest.approx(stats["median"], abs=1e-12)
    assert res.std_m == pytest.approx(stats["std"], abs=1e-12)
    assert res.max_m == pytest.approx(stats["max"], abs=1e-12)


def test_ate_index_association_for_zero_timestamps() -> None:
    ref = _circle()
    shifted = _transform(ref, np.array([0.3, -0.4, 0.0]))
    ref0 = Trajectory2D(np.zeros(N_CIRCLE), ref.poses)
    est0 = Trajectory2D(np.zeros(N_CIRCLE), shifted.poses)
    res = ate(ref0, est0, align=False, associate="index")
    assert res.n_pairs == N_CIRCLE
    assert res.rmse_m == pytest.approx(0.5, abs=1e-12)
    with pytest.raises(AdaptiveSlamError, match="equal length"):
        ate(ref0, Trajectory2D(np.zeros(5), shifted.poses[:5]), associate="index")
    with pytest.raises(AdaptiveSlamError, match="associate must be"):
        ate(ref, shifted, associate="nearest")


def test_ate_too_few_pairs_raises() -> None:
    ref = _circle()
    far = Trajectory2D(ref.timestamps + 100.0, ref.poses)
    with pytest.raises(AdaptiveSlamError, match="only 0 pose pairs associate"):
        ate(ref, far)
    two = Trajectory2D(ref.timestamps[:2], ref.poses[:2])
    with pytest.raises(AdaptiveSlamError, match="only 2 pose pairs associate"):
        ate(ref, two)


def test_ate_is_quiet(caplog: pytest.LogCaptureFixture, capsys: pytest.CaptureFixture[str]) -> None:
    # evo logs debug messages on every association and a warning when the longer trajectory's
    # timestamps are unsorted (here: the full circle shuffled against every other pose of it).
    full = _circle()
    ref = Trajectory2D(full.timestamps[::2], full.poses[::2])
    order = np.random.default_rng(1).permutation(N_CIRCLE)
    est = Trajectory2D(full.timestamps[order], full.poses[order])
    with caplog.at_level(logging.DEBUG, logger="evo"):
        evo_sync.associate_trajectories(_to_evo_direct(ref), _to_evo_direct(est))
        assert any(r.levelno == logging.WARNING for r in caplog.records)  # evo alone is noisy
        caplog.clear()
        res = ate(ref, est)
        rpe(ref, ref)
        assert logging.getLogger("evo").level == logging.DEBUG  # restored after the call
    assert res.n_pairs == N_CIRCLE // 2
    assert res.rmse_m == pytest.approx(0.0, abs=1e-9)
    assert [r for r in caplog.records if r.name.startswith("evo")] == []
    out = capsys.readouterr()
    assert out.out == "" and out.err == ""


def test_ate_to_dict() -> None:
    ref = _circle()
    d = ate(ref, _transform(ref, np.array([0.3, -0.4, 0.0])), align=False).to_dict()
    assert set(d) == {"rmse_m", "mean_m", "median_m", "std_m", "max_m", "n_pairs"}
    assert all(type(v) is float for v in d.values())
    assert d["rmse_m"] == pytest.approx(0.5)


# ---------------------------------------------------------------------------------------------
# (c) RPE with a constant drift per step
# ---------------------------------------------------------------------------------------------

TURN_B = 5.0 * DEG
DRIFT_A = 0.5 * DEG
STEP_LINE = np.array([1.0, 0.0, 0.0])
STEP_REF = np.array([1.0, 0.0, TURN_B])  # reference: 1 m forward and 5° left per step
STEP_EST = np.array([1.01, 0.0, TURN_B + DRIFT_A])  # estimate: 1 cm too long, 0.5° too much yaw
N_STEPS = 20


def _odometry(step: np.ndarray) -> Trajectory2D:
    poses = [np.zeros(3)]
    for _ in range(N_STEPS - 1):
        poses.append(se2.compose(poses[-1], step))
    return Trajectory2D(np.arange(N_STEPS, dtype=float), np.stack(poses))


def test_rpe_constant_drift_delta_1() -> None:
    # Every consecutive pair: E = STEP_REF⁻¹ ⊕ STEP_EST = (R(−5°)·(0.01, 0), 0.5°), so the
    # translational error is 0.01 m and the rotational one 0.5° for each of the 19 pairs.
    ref, est = _odometry(STEP_REF), _odometry(STEP_EST)
    res = rpe(ref, est)
    assert res.n_pairs == N_STEPS - 1
    assert res.trans_rmse_m == pytest.approx(0.01, abs=1e-9)
    assert res.trans_mean_m == pytest.approx(0.01, abs=1e-9)
    assert res.rot_rmse_deg == pytest.approx(0.5, abs=1e-7)
    assert res.rot_mean_deg == pytest.approx(0.5, abs=1e-7)
    # every pair is off by exactly 0.01 m / 0.5°: outliers only below those bounds
    assert rpe(ref, est, outlier_m=0.011, outlier_deg=0.6).n_outliers == 0
    assert rpe(ref, est, outlier_m=0.009).n_outliers == N_STEPS - 1
    assert rpe(ref, est, outlier_m=1.0, outlier_deg=0.4).n_outliers == N_STEPS - 1
    assert res.n_outliers == 0  # no bounds given
    # RPE is invariant to a rigid alignment.
    aligned = rpe(ref, est, align=True)
    assert aligned.trans_rmse_m == pytest.approx(0.01, abs=1e-9)
    assert aligned.rot_rmse_deg == pytest.approx(0.5, abs=1e-7)


def test_rpe_constant_drift_delta_2() -> None:
    # Over two steps the reference moves STEP_REF ⊕ STEP_REF = (1 + cos b, sin b, 2b) and the
    # estimate (1.01 (1 + cos(a + b)), 1.01 sin(a + b), 2(a + b)), with b = 5°, a = 0.5°.
    # E = ref_rel⁻¹ ⊕ est_rel is a rotated difference of the two, so
    #   trans = hypot(1.01 (1 + cos(a + b)) − (1 + cos b), 1.01 sin(a + b) − sin b) = 0.0214482 m,
    #   rot = 2a = 1°.
    ref, est = _odometry(STEP_REF), _odometry(STEP_EST)
    a, b = DRIFT_A, TURN_B
    expected_t = math.hypot(
        1.01 * (1 + math.cos(a + b)) - (1 + math.cos(b)), 1.01 * math.sin(a + b) - math.sin(b)
    )
    res = rpe(ref, est, delta=2)
    assert res.n_pairs == 9  # evo's consecutive pairs (0, 2), (2, 4), ..., (16, 18)
    assert res.trans_rmse_m == pytest.approx(expected_t, abs=1e-9)
    assert res.trans_mean_m == pytest.approx(0.0214482, abs=1e-6)
    assert res.rot_rmse_deg == pytest.approx(1.0, abs=1e-7)
    all_pairs = rpe(ref, est, delta=2, all_pairs=True)
    assert all_pairs.n_pairs == N_STEPS - 2
    assert all_pairs.trans_mean_m == pytest.approx(expected_t, abs=1e-9)


def test_rpe_straight_line_and_collinear_alignment() -> None:
    # Straight reference (1, 0, 0) per step against STEP_EST's drift relative to it,
    # (1.01, 0, 0.5°): E = (0.01, 0, 0.5°) per step. Aligning to a collinear reference is
    # impossible and raises a clear error.
    ref, est = _odometry(STEP_LINE), _odometry(np.array([1.01, 0.0, DRIFT_A]))
    res = rpe(ref, est)
    assert res.trans_mean_m == pytest.approx(0.01, abs=1e-9)
    assert res.rot_mean_deg == pytest.approx(0.5, abs=1e-7)
    with pytest.raises(AdaptiveSlamError, match="collinear"):
        rpe(ref, est, align=True)


def test_rpe_bad_arguments() -> None:
    ref = _odometry(STEP_REF)
    with pytest.raises(AdaptiveSlamError, match="delta_unit"):
        rpe(ref, ref, delta_unit="furlongs")
    with pytest.raises(AdaptiveSlamError, match="positive integer"):
        rpe(ref, ref, delta=1.5)
    with pytest.raises(AdaptiveSlamError, match="RPE with delta=100"):
        rpe(ref, ref, delta=100)


# ---------------------------------------------------------------------------------------------
# (d) relations derived from a reference trajectory
# ---------------------------------------------------------------------------------------------


def test_relations_from_trajectory_self_is_zero() -> None:
    ref = _circle()
    rel = relations_from_trajectory(ref)
    assert len(rel.t1) == N_CIRCLE - 1
    np.testing.assert_array_equal(rel.t1, ref.timestamps[:-1])
    np.testing.assert_array_equal(rel.t2, ref.timestamps[1:])
    # Consecutive chord of the circle: length 2 R sin(π / N), heading change 2π / N.
    np.testing.assert_allclose(
        np.hypot(rel.delta[:, 0], rel.delta[:, 1]), 2 * RADIUS * math.sin(math.pi / N_CIRCLE)
    )
    np.testing.assert_allclose(rel.delta[:, 2], 2 * math.pi / N_CIRCLE)
    res = relations_metric(ref, rel.t1, rel.t2, rel.delta)
    assert res.n_relations == N_CIRCLE - 1
    assert res.n_unmatched == 0
    assert res.trans_mean_m == pytest.approx(0.0, abs=1e-12)
    assert res.rot_mean_deg == pytest.approx(0.0, abs=1e-10)
    assert res.trans_sq_mean_m2 == pytest.approx(0.0, abs=1e-20)
    # The metric is invariant to a rigid transform of the whole estimate.
    moved = _transform(ref, np.array([3.0, -2.0, 40.0 * DEG]))
    assert relations_metric_from(moved, rel).trans_mean_m == pytest.approx(0.0, abs=1e-12)


def test_relations_from_trajectory_step_and_random() -> None:
    ref = _circle()
    rel = relations_from_trajectory(ref, step=3, n_random=10, seed=7)
    assert len(rel.t1) == (N_CIRCLE - 3) + 10
    np.testing.assert_allclose(rel.t2[: N_CIRCLE - 3] - rel.t1[: N_CIRCLE - 3], 0.3)
    assert np.all(rel.t1 < rel.t2)
    again = relations_from_trajectory(ref, step=3, n_random=10, seed=7)
    np.testing.assert_array_equal(rel.t1, again.t1)
    np.testing.assert_array_equal(rel.delta, again.delta)
    only_random = relations_from_trajectory(ref, mode="random", n_random=5, seed=7)
    assert len(only_random.t1) == 5
    assert relations_metric_from(ref, only_random).trans_mean_m == pytest.approx(0.0, abs=1e-12)
    # Against the offset circle the consecutive relations give a non-zero error.
    noisy = _circle(_radial_offsets())
    assert relations_metric_from(noisy, relations_from_trajectory(ref)).trans_mean_m > 0.1
    with pytest.raises(AdaptiveSlamError, match="mode"):
        relations_from_trajectory(ref, mode="loop")
    with pytest.raises(AdaptiveSlamError, match="no relations derived"):
        relations_from_trajectory(ref, mode="random")
