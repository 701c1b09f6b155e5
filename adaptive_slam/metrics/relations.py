"""The relations metric of Kümmerle et al. 2009 ("On measuring the accuracy of SLAM algorithms").

A relation ``(t1, t2, δ_ref)`` is a reference relative pose: the pose of the scan at ``t2`` in the
frame of the scan at ``t1``. For each relation the estimated relative pose is
``δ_est = x_t1⁻¹ ⊕ x_t2`` and the error is ``ε = δ_ref⁻¹ ⊕ δ_est`` (``between(δ_ref, δ_est)``);
its translational part ``|ε_xy|`` is in metres and its rotational part ``|ε_θ|`` in degrees. The
paper reports the mean and standard deviation of both the absolute errors and the squared errors;
standard deviations here are population ones (``ddof=0``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from adaptive_slam.errors import AdaptiveSlamError
from adaptive_slam.geometry.se2 import between_many
from adaptive_slam.geometry.trajectory import Trajectory2D

FloatArray = NDArray[np.float64]


class RelationsLike(Protocol):
    """Anything with relation arrays ``t1``, ``t2`` (N,) in s and ``delta`` (N, 3) [x, y, yaw]."""

    @property
    def t1(self) -> ArrayLike: ...

    @property
    def t2(self) -> ArrayLike: ...

    @property
    def delta(self) -> ArrayLike: ...


class RelationArrays(NamedTuple):
    """Relations as arrays: ``t1``, ``t2`` (N,) in seconds, ``delta`` (N, 3) as [x, y, yaw]."""

    t1: FloatArray
    t2: FloatArray
    delta: FloatArray


@dataclass(frozen=True, eq=False)
class RelationsResult:
    """Statistics of the relations metric; translations in metres, rotations in degrees.

    ``trans_errors_m`` and ``rot_errors_deg`` hold one error per matched relation (in input order);
    ``matched`` (N,) marks which of the N input relations were evaluated.
    """

    n_relations: int
    n_unmatched: int
    trans_mean_m: float
    trans_std_m: float
    rot_mean_deg: float
    rot_std_deg: float
    trans_sq_mean_m2: float
    trans_sq_std_m2: float
    rot_sq_mean_deg2: float
    rot_sq_std_deg2: float
    trans_errors_m: FloatArray
    rot_errors_deg: FloatArray
    matched: NDArray[np.bool_]

    def to_dict(self) -> dict[str, float]:
        """The scalar statistics as a flat ``{name: float}`` dict (no arrays), for metrics.json."""
        return {
            "n_relations": float(self.n_relations),
            "n_unmatched": float(self.n_unmatched),
            "trans_mean_m": self.trans_mean_m,
            "trans_std_m": self.trans_std_m,
            "rot_mean_deg": self.rot_mean_deg,
            "rot_std_deg": self.rot_std_deg,
            "trans_sq_mean_m2": self.trans_sq_mean_m2,
            "trans_sq_std_m2": self.trans_sq_std_m2,
            "rot_sq_mean_deg2": self.rot_sq_mean_deg2,
            "rot_sq_std_deg2": self.rot_sq_std_deg2,
        }


def _check_relations(
    t1: ArrayLike, t2: ArrayLike, delta: ArrayLike
) -> tuple[FloatArray, FloatArray, FloatArray]:
    a = np.asarray(t1, dtype=float).reshape(-1)
    b = np.asarray(t2, dtype=float).reshape(-1)
    d = np.asarray(delta, dtype=float)
    if d.ndim == 1 and d.size == 3:
        d = d.reshape(1, 3)
    if d.ndim != 2 or d.shape[1] != 3:
        raise AdaptiveSlamError(f"relation deltas must have shape (N, 3), got {d.shape}")
    if not (len(a) == len(b) == len(d)):
        raise AdaptiveSlamError(
            f"relation arrays differ in length: t1 {len(a)}, t2 {len(b)}, delta {len(d)}"
        )
    if len(a) == 0:
        raise AdaptiveSlamError("no relations given")
    for name, arr in (("t1", a), ("t2", b), ("delta", d)):
        if not np.all(np.isfinite(arr)):
            raise AdaptiveSlamError(f"relation array {name} holds NaN or infinite values")
    return a, b, d


def _lookup(
    sorted_times: FloatArray, order: NDArray[np.intp], query: FloatArray, tol: float
) -> tuple[NDArray[np.intp], NDArray[np.bool_]]:
    """Trajectory index of the nearest time to each query, and whether it is within ``tol``."""
    n = len(sorted_times)
    right = np.clip(np.searchsorted(sorted_times, query), 0, n - 1)
    left = np.clip(right - 1, 0, n - 1)
    d_right = np.abs(sorted_times[right] - query)
    d_left = np.abs(sorted_times[left] - query)
    best = np.where(d_left <= d_right, left, right)
    ok = np.minimum(d_left, d_right) <= tol
    return order[best], ok


def _span(values: FloatArray) -> str:
    return f"[{values.min():.6f}, {values.max():.6f}] s"


def relations_metric(
    estimate: Trajectory2D,
    t1: ArrayLike,
    t2: ArrayLike,
    delta: ArrayLike,
    *,
    time_tolerance_s: float = 1e-3,
) -> RelationsResult:
    """Kümmerle et al. 2009 relations metric of an estimated planar trajectory.

    ``t1``, ``t2`` (N,) are relation timestamps in seconds and ``delta`` (N, 3) the reference
    relative poses [x (m), y (m), yaw (rad)] of the scan at ``t2`` in the frame of the scan at
    ``t1``. Each timestamp is matched to the nearest estimate timestamp within
    ``time_tolerance_s``; relations with an unmatched end, or whose two ends match the same
    estimate pose (a tolerance wider than the gap between two scans of the relations' log),
    are skipped and counted in ``n_unmatched``. Raises AdaptiveSlamError when no relation
    matches, or when the estimate has duplicate timestamps (the look-up would be ambiguous).
    """
    a, b, d = _check_relations(t1, t2, delta)
    if len(estimate) == 0:
        raise AdaptiveSlamError("the estimated trajectory is empty")
    times = estimate.timestamps
    order = np.argsort(times, kind="stable")
    sorted_times = times[order]
    if len(sorted_times) > 1 and np.any(np.diff(sorted_times) <= 0.0):
        n_dup = int(np.count_nonzero(np.diff(sorted_times) <= 0.0))
        raise AdaptiveSlamError(
            f"the estimated trajectory has {n_dup} duplicate timestamps; relations cannot be "
            "looked up by time"
        )
    i1, ok1 = _lookup(sorted_times, order, a, time_tolerance_s)
    i2, ok2 = _lookup(sorted_times, order, b, time_tolerance_s)
    matched = ok1 & ok2 & (i1 != i2)  # two ends on one pose: a relation the estimate lacks
    n_matched = int(np.count_nonzero(matched))
    if n_matched == 0:
        raise AdaptiveSlamError(
            f"none of the {len(a)} relations match the estimated trajectory's timestamps within "
            f"{time_tolerance_s} s: relations span {_span(np.concatenate([a, b]))}, "
            f"the estimate spans {_span(times)} ({len(times)} poses)"
        )
    poses = estimate.poses
    delta_est = between_many(poses[i1[matched]], poses[i2[matched]])
    eps = between_many(d[matched], delta_est)
    trans = np.hypot(eps[:, 0], eps[:, 1])
    rot = np.abs(np.degrees(eps[:, 2]))
    trans_sq, rot_sq = trans**2, rot**2
    return RelationsResult(
        n_relations=n_matched,
        n_unmatched=len(a) - n_matched,
        trans_mean_m=float(trans.mean()),
        trans_std_m=float(trans.std()),
        rot_mean_deg=float(rot.mean()),
        rot_std_deg=float(rot.std()),
        trans_sq_mean_m2=float(trans_sq.mean()),
        trans_sq_std_m2=float(trans_sq.std()),
        rot_sq_mean_deg2=float(rot_sq.mean()),
        rot_sq_std_deg2=float(rot_sq.std()),
        trans_errors_m=trans,
        rot_errors_deg=rot,
        matched=matched,
    )


def relations_metric_from(
    estimate: Trajectory2D, relations: RelationsLike, *, time_tolerance_s: float = 1e-3
) -> RelationsResult:
    """``relations_metric`` on any object with ``t1``, ``t2`` (N,) and ``delta`` (N, 3) attributes.

    Accepts e.g. the datasets' ``Relations`` or a ``RelationArrays``; units as in
    ``relations_metric``.
    """
    return relations_metric(
        estimate,
        relations.t1,
        relations.t2,
        relations.delta,
        time_tolerance_s=time_tolerance_s,
    )


def relations_from_trajectory(
    reference: Trajectory2D,
    *,
    mode: str = "consecutive",
    step: int = 1,
    n_random: int = 0,
    seed: int = 0,
) -> RelationArrays:
    """Derive relations from a reference trajectory, for when no relations file exists.

    ``mode="consecutive"`` yields the pairs (i, i + step) over the N poses; ``mode="random"``
    yields none of those. Either mode then adds ``n_random`` pairs (i < j) drawn with
    ``numpy.random.default_rng(seed)``. Returns ``RelationArrays`` with ``t1``, ``t2`` (M,) in
    seconds and ``delta`` (M, 3) = ``x_i⁻¹ ⊕ x_j`` [x (m), y (m), yaw (rad)].
    """
    n = len(reference)
    if mode not in ("consecutive", "random"):
        raise AdaptiveSlamError(f"relations mode must be 'consecutive' or 'random', got {mode!r}")
    if step < 1:
        raise AdaptiveSlamError(f"relations step must be >= 1, got {step}")
    if n_random < 0:
        raise AdaptiveSlamError(f"n_random must be >= 0, got {n_random}")
    if n < 2:
        raise AdaptiveSlamError(f"need at least 2 reference poses to derive relations, got {n}")
    firsts: list[NDArray[np.int64]] = []
    seconds: list[NDArray[np.int64]] = []
    if mode == "consecutive":
        i = np.arange(0, max(n - step, 0), dtype=np.int64)
        firsts.append(i)
        seconds.append(i + step)
    if n_random > 0:
        rng = np.random.default_rng(seed)
        a = rng.integers(0, n, size=n_random)
        # A second index != a: offset by 1..n-1 modulo n.
        b = (a + rng.integers(1, n, size=n_random)) % n
        firsts.append(np.minimum(a, b).astype(np.int64))
        seconds.append(np.maximum(a, b).astype(np.int64))
    i1 = np.concatenate(firsts) if firsts else np.zeros(0, dtype=np.int64)
    i2 = np.concatenate(seconds) if seconds else np.zeros(0, dtype=np.int64)
    if len(i1) == 0:
        raise AdaptiveSlamError(
            f"no relations derived from {n} poses (mode={mode!r}, step={step}, n_random={n_random})"
        )
    poses = reference.poses
    return RelationArrays(
        t1=reference.timestamps[i1].copy(),
        t2=reference.timestamps[i2].copy(),
        delta=between_many(poses[i1], poses[i2]),
    )
