"""Where a 2D SLAM run's global error comes from, measured against a reference trajectory.

ATE says how far off a run ended up, not why. On the shared CARMEN logs the causes are few: a
loop closure that the verification accepted at a wrong pose, or a place the robot truly came
back to that no closure search looked at because the estimate had drifted beyond the candidate
radius (the third, a wrong tracking step, is ``rpe_bad_steps``). This module counts both from
the finished run and a reference, so a user can see which part of the back-end to work on.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from adaptive_slam.geometry import se2
from adaptive_slam.geometry.trajectory import Trajectory2D

FloatArray = NDArray[np.float64]


@dataclass
class LoopDiagnostics:
    """``wrong_loops``: accepted closures whose measured relative pose is off the reference's by
    more than the bounds, as ``(keyframe i, keyframe j, scan i, scan j, error m, error deg)``;
    ``n_loops_checked``: closures whose two keyframes have a reference pose. ``n_revisits``:
    keyframes that truly came within ``revisit_m`` of a keyframe at least the loop search's
    minimum separation older; ``missed_revisits``: those of them where every such old keyframe
    was estimated farther away than the search radius, as ``(keyframe, scan, estimated
    distance m)``; no search could have proposed a closure there."""

    n_loops_checked: int = 0
    wrong_loops: list[tuple[int, int, int, int, float, float]] = field(default_factory=list)
    n_revisits: int = 0
    missed_revisits: list[tuple[int, int, float]] = field(default_factory=list)

    def to_metrics(self) -> dict[str, Any]:
        """The fields ``metrics.json`` carries."""
        return {
            "loops_checked": self.n_loops_checked,
            "loops_wrong": len(self.wrong_loops),
            "loops_wrong_detail": [list(w) for w in self.wrong_loops],
            "revisits": self.n_revisits,
            "revisits_beyond_search_radius": len(self.missed_revisits),
        }


def reference_at(
    reference: Trajectory2D, times: FloatArray, max_time_diff_s: float = 0.01
) -> tuple[FloatArray, NDArray[np.bool_]]:
    """The reference pose nearest in time to each of ``times`` (M, 3), and which of them lie
    within ``max_time_diff_s`` (the others are NaN)."""
    t_ref = np.asarray(reference.timestamps, dtype=float)
    order = np.argsort(t_ref)
    t_sorted = t_ref[order]
    q = np.asarray(times, dtype=float)
    after = np.searchsorted(t_sorted, q)  # the neighbours on either side, clipped to the ends
    lo = np.clip(after - 1, 0, len(t_sorted) - 1)
    hi = np.clip(after, 0, len(t_sorted) - 1)
    pick = np.where(np.abs(t_sorted[lo] - q) <= np.abs(t_sorted[hi] - q), lo, hi)
    valid = np.abs(t_sorted[pick] - q) <= max_time_diff_s
    poses = np.asarray(reference.poses, dtype=float)[order[pick]].copy()
    poses[~valid] = np.nan
    return poses, valid


def loop_diagnostics(
    loops: list[tuple[int, int, FloatArray]],
    keyframe_poses: FloatArray,
    keyframe_reference: FloatArray,
    keyframe_scans: NDArray[np.int64],
    *,
    min_separation: int,
    search_radius_m: float,
    wrong_m: float = 0.3,
    wrong_deg: float = 3.0,
    revisit_m: float = 1.5,
) -> LoopDiagnostics:
    """Check the accepted ``loops`` (i, j, measured pose of j in i's frame) and the revisits
    against ``keyframe_reference`` (K, 3; NaN rows have no reference), with the run's estimated
    ``keyframe_poses`` (K, 3) and the keyframes' scan indices."""
    out = LoopDiagnostics()
    ref = np.asarray(keyframe_reference, dtype=float)
    est = np.asarray(keyframe_poses, dtype=float)
    has_ref = np.all(np.isfinite(ref), axis=1)
    for i, j, measured in loops:
        if not (has_ref[i] and has_ref[j]):
            continue
        out.n_loops_checked += 1
        err = se2.between(se2.between(ref[i], ref[j]), np.asarray(measured, dtype=float))
        err_m, err_deg = float(np.hypot(err[0], err[1])), float(np.degrees(abs(err[2])))
        if err_m > wrong_m or err_deg > wrong_deg:
            scans = (int(keyframe_scans[i]), int(keyframe_scans[j]))
            out.wrong_loops.append((i, j, *scans, round(err_m, 3), round(err_deg, 2)))
    ids = np.flatnonzero(has_ref)
    if len(ids) < 2:
        return out
    pairs = cKDTree(ref[ids, :2]).query_pairs(revisit_m, output_type="ndarray")
    if len(pairs) == 0:
        return out
    a, b = ids[pairs[:, 0]], ids[pairs[:, 1]]
    old, new = np.minimum(a, b), np.maximum(a, b)
    keep = new - old >= min_separation
    old, new = old[keep], new[keep]
    if len(new) == 0:
        return out
    est_dist = np.hypot(*(est[old, :2] - est[new, :2]).T)
    nearest = np.full(len(est), np.inf)
    np.minimum.at(nearest, new, est_dist)
    revisiting = np.flatnonzero(np.isfinite(nearest))
    out.n_revisits = int(len(revisiting))
    for j in revisiting[nearest[revisiting] > search_radius_m]:
        out.missed_revisits.append((int(j), int(keyframe_scans[j]), round(float(nearest[j]), 2)))
    return out
