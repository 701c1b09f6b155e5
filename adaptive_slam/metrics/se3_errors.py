"""Trajectory errors of 3D (SE(3)) trajectories via evo: ATE_T, ATE_R and RPE.

``se3_errors(ref_poses, est_poses, times)`` takes already associated poses (the same times; use
``datasets.lio_sequence.interpolate_poses`` to bring a reference to an estimate's times), aligns
the estimate to the reference with evo's SE(3) Umeyama alignment (``PosePath3D.align``, no
scale) and returns evo's APE RMSE of the translation part (ATE_T, metres) and of the rotation
angle (ATE_R, degrees), and the RPE RMSE over pairs ``rpe_delta_frames`` apart (translation
metres, rotation degrees; unaligned, as RPE is invariant to it). ``path_length_m`` is the
reference's, so ``ATE_T / path_length_m`` is the drift share the issue's target asks for.

The Umeyama alignment fits positions only, so its rotation about an axis along which the
reference hardly spreads is fitted to the errors themselves: on a (nearly) straight drive the
roll about the road is free and ATE_R can read tens of degrees for a rotation error of one.
``spread_m`` (3,) gives the reference's RMS spread along its principal axes (one small entry:
a line; the smallest small: a plane), and ``ATE_R_origin_deg`` is the rotation APE after evo's
``align_origin`` (first poses made equal), which such paths leave well defined.
"""

from __future__ import annotations

import copy
from typing import Any

import numpy as np
from evo import EvoException
from evo.core import metrics as evo_metrics
from evo.core.trajectory import PoseTrajectory3D
from evo.core.units import Unit
from numpy.typing import ArrayLike

from adaptive_slam.errors import AdaptiveSlamError
from adaptive_slam.metrics.ate import _quiet_evo


def _traj(poses: ArrayLike, times: ArrayLike, name: str) -> PoseTrajectory3D:
    p = np.asarray(poses, dtype=np.float64)
    if p.ndim != 3 or p.shape[1:] != (4, 4) or len(p) < 3:
        raise AdaptiveSlamError(f"{name}: need at least 3 poses (N, 4, 4), got shape {p.shape}")
    if not np.all(np.isfinite(p)):
        raise AdaptiveSlamError(f"{name} holds NaN or infinite poses")
    return PoseTrajectory3D(poses_se3=list(p), timestamps=np.asarray(times, dtype=np.float64))


def se3_errors(
    ref_poses: ArrayLike, est_poses: ArrayLike, times: ArrayLike, rpe_delta_frames: int = 10
) -> dict[str, Any]:
    """ATE_T [m], ATE_R [deg] (SE(3)-aligned RMSE), RPE_T [m] and RPE_R [deg] (RMSE over pairs
    ``rpe_delta_frames`` apart), ``path_length_m`` and ``ATE_T_percent`` of associated poses."""
    ref = _traj(ref_poses, times, "reference")
    est = _traj(est_poses, times, "estimate")
    if ref.num_poses != est.num_poses:
        raise AdaptiveSlamError(f"{ref.num_poses} reference but {est.num_poses} estimate poses")
    out: dict[str, Any] = {}
    with _quiet_evo():
        aligned = copy.deepcopy(est)
        try:
            aligned.align(ref, correct_scale=False)
        except EvoException as exc:
            raise AdaptiveSlamError(f"Umeyama alignment failed ({exc})") from None
        for key, relation in (
            ("ATE_T_m", evo_metrics.PoseRelation.translation_part),
            ("ATE_R_deg", evo_metrics.PoseRelation.rotation_angle_deg),
        ):
            ape = evo_metrics.APE(relation)
            ape.process_data((ref, aligned))
            out[key] = float(ape.get_statistic(evo_metrics.StatisticsType.rmse))
        delta = int(min(rpe_delta_frames, ref.num_poses - 1))
        for key, relation in (
            ("RPE_T_m", evo_metrics.PoseRelation.translation_part),
            ("RPE_R_deg", evo_metrics.PoseRelation.rotation_angle_deg),
        ):
            rpe = evo_metrics.RPE(relation, delta, Unit.frames, all_pairs=False)
            rpe.process_data((ref, est))
            out[key] = float(rpe.get_statistic(evo_metrics.StatisticsType.rmse))
        origin = copy.deepcopy(est)
        origin.align_origin(ref)
        ape = evo_metrics.APE(evo_metrics.PoseRelation.rotation_angle_deg)
        ape.process_data((ref, origin))
        out["ATE_R_origin_deg"] = float(ape.get_statistic(evo_metrics.StatisticsType.rmse))
    centred = ref.positions_xyz - ref.positions_xyz.mean(axis=0)
    spread = np.linalg.svd(centred, compute_uv=False) / np.sqrt(len(centred))
    out["spread_m"] = [float(v) for v in spread]
    length = float(ref.path_length)
    out["path_length_m"] = length
    out["ATE_T_percent"] = 100.0 * out["ATE_T_m"] / length if length > 0 else float("nan")
    out["rpe_delta_frames"] = float(delta)
    out["n_poses"] = float(ref.num_poses)
    return out
