"""Absolute trajectory error (ATE) and relative pose error (RPE) of planar trajectories, via evo.

A planar pose [x, y, theta] becomes an SE(3) pose with z = 0 and a rotation by theta about z. Poses
are associated by timestamp with ``evo.core.sync.associate_trajectories`` (or by index, for logs
without usable times) and the estimate is optionally aligned to the reference with Umeyama's SE(3)
method (``PosePath3D.align``). evo's log output is silenced while these functions run.
"""

from __future__ import annotations

import contextlib
import copy
import logging
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np
from evo import EvoException
from evo.core import metrics as evo_metrics
from evo.core import sync as evo_sync
from evo.core.trajectory import PoseTrajectory3D
from evo.core.units import Unit

from adaptive_slam.errors import AdaptiveSlamError
from adaptive_slam.geometry.trajectory import Trajectory2D

MIN_PAIRS = 3

_DELTA_UNITS = {
    "frames": Unit.frames,
    "meters": Unit.meters,
    "m": Unit.meters,
    "degrees": Unit.degrees,
    "deg": Unit.degrees,
    "radians": Unit.radians,
    "rad": Unit.radians,
}


@dataclass(frozen=True)
class TrajectoryErrorResult:
    """Statistics of the absolute translational error over ``n_pairs`` pose pairs, in metres."""

    rmse_m: float
    mean_m: float
    median_m: float
    std_m: float
    max_m: float
    n_pairs: int

    def to_dict(self) -> dict[str, float]:
        """The statistics as a flat ``{name: float}`` dict, e.g. for metrics.json."""
        return {
            "rmse_m": self.rmse_m,
            "mean_m": self.mean_m,
            "median_m": self.median_m,
            "std_m": self.std_m,
            "max_m": self.max_m,
            "n_pairs": float(self.n_pairs),
        }


@dataclass(frozen=True)
class RelativePoseErrorResult:
    """RPE statistics over ``n_pairs`` pose pairs: translation in metres, rotation in degrees;
    ``n_outliers``: the pairs off by more than the outlier bounds given to :func:`rpe` (0 when
    none were given)."""

    trans_rmse_m: float
    trans_mean_m: float
    rot_rmse_deg: float
    rot_mean_deg: float
    n_pairs: int
    n_outliers: int = 0

    def to_dict(self) -> dict[str, float]:
        """The statistics as a flat ``{name: float}`` dict, e.g. for metrics.json."""
        return {
            "trans_rmse_m": self.trans_rmse_m,
            "trans_mean_m": self.trans_mean_m,
            "rot_rmse_deg": self.rot_rmse_deg,
            "rot_mean_deg": self.rot_mean_deg,
            "n_pairs": float(self.n_pairs),
            "n_outliers": float(self.n_outliers),
        }


@contextlib.contextmanager
def _quiet_evo() -> Iterator[None]:
    """Raise the level of evo's loggers to ERROR for the duration of the block."""
    logger = logging.getLogger("evo")
    previous = logger.level
    logger.setLevel(logging.ERROR)
    try:
        yield
    finally:
        logger.setLevel(previous)


def to_evo(trajectory: Trajectory2D, name: str | None = None) -> PoseTrajectory3D:
    """Convert a planar trajectory to an evo ``PoseTrajectory3D`` (z = 0, yaw quaternion)."""
    if len(trajectory) == 0:
        raise AdaptiveSlamError(f"{name or 'trajectory'} is empty")
    poses = trajectory.poses
    if not np.all(np.isfinite(poses)):
        raise AdaptiveSlamError(f"{name or 'trajectory'} holds NaN or infinite poses")
    xyz = np.column_stack([poses[:, 0], poses[:, 1], np.zeros(len(poses))])
    half = 0.5 * poses[:, 2]
    zeros = np.zeros(len(poses))
    quat_wxyz = np.column_stack([np.cos(half), zeros, zeros, np.sin(half)])
    return PoseTrajectory3D(
        positions_xyz=xyz,
        orientations_quat_wxyz=quat_wxyz,
        timestamps=trajectory.timestamps.copy(),
        name=name,
    )


def _associate(
    reference: Trajectory2D,
    estimate: Trajectory2D,
    associate: str,
    max_time_diff_s: float,
) -> tuple[PoseTrajectory3D, PoseTrajectory3D]:
    ref = to_evo(reference, "reference")
    est = to_evo(estimate, "estimate")
    if associate == "index":
        if len(reference) != len(estimate):
            raise AdaptiveSlamError(
                f"associate='index' needs trajectories of equal length, got reference "
                f"{len(reference)} and estimate {len(estimate)} poses"
            )
        ref_sync, est_sync = ref, est
    elif associate == "time":
        try:
            ref_sync, est_sync = evo_sync.associate_trajectories(ref, est, max_diff=max_time_diff_s)
        except EvoException:
            ref_sync = est_sync = None
    else:
        raise AdaptiveSlamError(f"associate must be 'time' or 'index', got {associate!r}")
    n_pairs = 0 if est_sync is None else est_sync.num_poses
    if ref_sync is None or est_sync is None or n_pairs < MIN_PAIRS:
        raise AdaptiveSlamError(
            f"only {n_pairs} pose pairs associate (need {MIN_PAIRS}) between the reference "
            f"({len(reference)} poses, t in {_span(reference)}) and the estimate "
            f"({len(estimate)} poses, t in {_span(estimate)}) with associate={associate!r}, "
            f"max_time_diff_s={max_time_diff_s}"
        )
    return ref_sync, est_sync


def _span(trajectory: Trajectory2D) -> str:
    t = trajectory.timestamps
    if len(t) == 0:
        return "[]"
    return f"[{t.min():.6f}, {t.max():.6f}] s"


def _align(ref: PoseTrajectory3D, est: PoseTrajectory3D, correct_scale: bool) -> PoseTrajectory3D:
    aligned = copy.deepcopy(est)
    try:
        aligned.align(ref, correct_scale=correct_scale)
    except EvoException as exc:
        raise AdaptiveSlamError(
            f"Umeyama alignment of {est.num_poses} poses failed ({exc}); collinear or "
            "coincident positions cannot be aligned, pass align=False"
        ) from None
    return aligned


def _stats(metric: Any) -> dict[str, float]:
    return {k: float(v) for k, v in metric.get_all_statistics().items()}


def ate(
    reference: Trajectory2D,
    estimate: Trajectory2D,
    *,
    align: bool = True,
    correct_scale: bool = False,
    max_time_diff_s: float = 0.01,
    associate: str = "time",
) -> TrajectoryErrorResult:
    """Absolute trajectory error (evo's APE, translation part) of ``estimate`` vs ``reference``.

    Poses (N, 3) [x, y, theta] are associated by nearest timestamp within ``max_time_diff_s``
    seconds (``associate="time"``) or by index (``associate="index"``, equal lengths only); with
    ``align`` the estimate is first Umeyama-aligned in SE(3) (Sim(3) if ``correct_scale``). Errors
    in metres. Raises AdaptiveSlamError when fewer than 3 pairs associate.
    """
    with _quiet_evo():
        ref, est = _associate(reference, estimate, associate, max_time_diff_s)
        if align or correct_scale:
            est = _align(ref, est, correct_scale)
        metric = evo_metrics.APE(evo_metrics.PoseRelation.translation_part)
        metric.process_data((ref, est))
        stats = _stats(metric)
    return TrajectoryErrorResult(
        rmse_m=stats["rmse"],
        mean_m=stats["mean"],
        median_m=stats["median"],
        std_m=stats["std"],
        max_m=stats["max"],
        n_pairs=int(ref.num_poses),
    )


def rpe(
    reference: Trajectory2D,
    estimate: Trajectory2D,
    *,
    delta: float = 1,
    delta_unit: str = "frames",
    align: bool = False,
    all_pairs: bool = False,
    max_time_diff_s: float = 0.01,
    associate: str = "time",
    outlier_m: float | None = None,
    outlier_deg: float | None = None,
) -> RelativePoseErrorResult:
    """Relative pose error (evo's RPE) of ``estimate`` vs ``reference`` over pairs ``delta`` apart.
    With ``outlier_m`` / ``outlier_deg``, ``n_outliers`` counts the pairs whose translational
    error exceeds ``outlier_m`` or whose rotation error exceeds ``outlier_deg`` (with delta = 1
    frame: the steps a tracker got wrong — less chaotic than the ATE, where one wrong step
    shifts everything after it).

    ``delta_unit`` is one of "frames", "meters", "degrees", "radians" (evo's units; pairs are
    chosen on the associated estimate as evo does by default); ``all_pairs`` uses every pair
    instead of consecutive ones. Association and ``align`` as in ``ate``. Returns the translational
    RMSE and mean in metres and the rotation-angle RMSE and mean in degrees; raises
    AdaptiveSlamError when fewer than 3 poses associate or no pair is ``delta`` apart.
    """
    unit = _DELTA_UNITS.get(delta_unit)
    if unit is None:
        raise AdaptiveSlamError(
            f"delta_unit must be one of {sorted(_DELTA_UNITS)}, got {delta_unit!r}"
        )
    if unit is Unit.frames and (delta < 1 or float(delta) != int(delta)):
        raise AdaptiveSlamError(f"delta in frames must be a positive integer, got {delta!r}")
    if delta <= 0:
        raise AdaptiveSlamError(f"delta must be positive, got {delta!r}")
    with _quiet_evo():
        ref, est = _associate(reference, estimate, associate, max_time_diff_s)
        if align:
            est = _align(ref, est, False)
        delta_value: float = int(delta) if unit is Unit.frames else float(delta)
        try:
            trans = evo_metrics.RPE(
                evo_metrics.PoseRelation.translation_part, delta_value, unit, all_pairs=all_pairs
            )
            trans.process_data((ref, est))
            rot = evo_metrics.RPE(
                evo_metrics.PoseRelation.rotation_angle_deg, delta_value, unit, all_pairs=all_pairs
            )
            rot.process_data((ref, est))
        except EvoException as exc:
            raise AdaptiveSlamError(
                f"RPE with delta={delta} {delta_unit} over {ref.num_poses} associated poses "
                f"failed: {exc}"
            ) from None
        trans_stats, rot_stats = _stats(trans), _stats(rot)
    over = np.zeros(len(trans.error), dtype=bool)
    if outlier_m is not None:
        over |= np.asarray(trans.error) > outlier_m
    if outlier_deg is not None:
        over |= np.asarray(rot.error) > outlier_deg
    return RelativePoseErrorResult(
        trans_rmse_m=trans_stats["rmse"],
        trans_mean_m=trans_stats["mean"],
        rot_rmse_deg=rot_stats["rmse"],
        rot_mean_deg=rot_stats["mean"],
        n_pairs=int(len(trans.error)),
        n_outliers=int(over.sum()),
    )
