"""Tracking of the 2D SLAM: each scan's pose from its prediction (constant velocity or the log's
odometry), matched by ICP from local hypotheses against the previous scan or the local map, a
correlative search when the local match is poor, a motion prior along unobservable directions,
and (``revise_previous``) the previous scan's runner-up pose kept for the next scan to decide."""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.linalg import _umath_linalg
from numpy.typing import NDArray

from adaptive_slam.datasets.scan import LaserScan
from adaptive_slam.geometry import se2
from adaptive_slam.icp2d.constrainability import constrainability_and_eigenvalues
from adaptive_slam.icp2d.correlative import (
    CorrelativeOptions,
    LikelihoodGrid,
    correlative_match,
)
from adaptive_slam.icp2d.matchers import IcpOptions, RegistrationResult, register
from adaptive_slam.icp2d.target import TargetCloud
from adaptive_slam.slam2d.config import Slam2DConfig
from adaptive_slam.slam2d.keyframes import KeyframeMap, crop
from adaptive_slam.slam2d.visibility import seen_through_any

FloatArray = NDArray[np.float64]


@dataclass
class Match:
    pose: FloatArray
    icp: RegistrationResult
    inlier_ratio: float
    fallback: bool
    conflict_ratio: float = 0.0  # share of points in the local map's seen-through space
    # the nearest ``target`` point of each scan point at the ICP's transform (distances,
    # indices), for the stats of the chosen match
    nearest: tuple[FloatArray, NDArray[np.intp]] | None = field(default=None, repr=False)
    target: TargetCloud | None = field(default=None, repr=False)


@dataclass
class Rival:
    """The runner-up pose of the last tracked scan, kept for one scan (``revise_previous``):
    ``pose`` in the world, ``motion`` from the scan before, ``rank`` and the chosen pose's
    ``chosen_rank``, ``shape`` of its ICP information, ``keyframe`` id once committed."""

    pose: FloatArray
    motion: FloatArray
    rank: float
    chosen_rank: float
    shape: FloatArray | None
    keyframe: int | None = None


def _eigh(matrix: FloatArray) -> tuple[FloatArray, FloatArray]:
    """``np.linalg.eigh`` of a finite symmetric matrix by the LAPACK gufunc it calls (the same
    eigenpairs without its per-call checks; twice per scan); np.linalg.eigh itself, and its
    error, where that does not converge."""
    evals, evecs = _umath_linalg.eigh_lo(matrix, signature="d->dd")
    if not (np.isfinite(evals).all() and np.isfinite(evecs).all()):
        return np.linalg.eigh(matrix)
    return evals, evecs


def translation_shape(icp: RegistrationResult, min_ratio: float) -> FloatArray | None:
    """The ICP's translational information (rotation marginalised), in the frame of the aligned
    scan and scaled to a largest eigenvalue of 1 (smaller ones floored at ``min_ratio``)."""
    hess = icp.hessian
    if not icp.success or hess[2, 2] <= 0 or not np.isfinite(hess).all():
        return None
    h_tt = hess[:2, :2] - hess[:2, 2][:, None] * hess[2, :2][None, :] / hess[2, 2]  # np.outer's
    evals, evecs = _eigh(h_tt)
    if evals[1] <= 0:
        return None
    evals = np.maximum(evals / evals[1], min_ratio)
    rot = se2.rotation(float(icp.transform[2]))  # H is over the target-frame translation
    local = rot.T @ evecs  # eigenvectors in the scan's own frame
    return np.asarray(local @ np.diag(evals) @ local.T)


class Tracker:
    """The tracking state of the SLAM — the last pose and motion, the odometry reading, the
    previous scan (scan2scan), the recent speeds, the current scan's candidates and the runner-ups
    — and the matching that moves it; aligns to ``kmap``'s local map, counts in ``counters``."""

    def __init__(self, config: Slam2DConfig, kmap: KeyframeMap, counters: dict[str, int]) -> None:
        self.config = config
        self.kmap = kmap
        self.counters = counters
        self.last_pose = np.zeros(3)
        self.motion = np.zeros(3)
        self.last_odom: FloatArray | None = None
        self.prev_points: TargetCloud | None = None
        self.last_shape: FloatArray | None = None
        self.odometry_predicted = False  # whether the current scan's prediction is odometry's
        self.speeds: list[float] = []
        self.candidates: list[Match] = []  # every match the current scan's search refined
        self.rival: Rival | None = None  # the previous scan's runner-up, for revise_previous
        self.rival_candidate: Rival | None = None  # the pending scan's, until it is committed

    def predict(self, scan: LaserScan) -> FloatArray:
        self.odometry_predicted = False
        if self.config.tracking.use_odometry and scan.odometry is not None:
            odom = np.asarray(scan.odometry, dtype=float)
            if self.last_odom is not None:
                delta = se2.between(self.last_odom, odom)
                self.last_odom = odom
                self.odometry_predicted = True
                return se2.compose(self.last_pose, delta)
            self.last_odom = odom
        return se2.compose(self.last_pose, self.motion)

    def target_and_frame(self) -> tuple[TargetCloud, FloatArray]:
        """What a scan is aligned to — the previous scan (scan2scan) or the local map — and the
        pose of that target's frame in the world."""
        if self.config.tracking.mode == "scan2scan":
            assert self.prev_points is not None
            return self.prev_points, self.last_pose
        assert self.kmap.local is not None
        return self.kmap.local, np.zeros(3)

    def track_branch(self, points: FloatArray, prediction: FloatArray) -> tuple[Match, float]:
        """Match a scan from ``prediction`` against the current target; its rank."""
        self.candidates = []
        match = self.resolve_degeneracy(points, self.match(points, prediction))
        return match, self.rank(match, prediction)

    def track_with_revision(
        self, points: FloatArray, prediction: FloatArray, rival: Rival | None
    ) -> tuple[Match, FloatArray, bool]:
        """Match the scan; with a runner-up for the previous scan (``revise_previous``), also
        match it as if the previous scan had been at the runner-up pose — its local map, its
        motion — and keep the branch whose two ranks (previous scan + this one) sum higher.

        Single-scan ranking rarely errs on a correct map, but when it does (two near-equal fits,
        a corridor a metre on), the next scans are matched against the wrong map from a wrong
        prediction and the error cascades; the next scan is usually what tells the two apart.
        Taking the runner-up moves the previous keyframe (its odometry edge is replaced) and
        rebuilds the local map. Returns the match, the prediction it ranked against, and
        whether the previous scan was revised."""
        t = self.config.tracking
        speeds = list(self.speeds) if rival is not None else []  # branch B starts from these
        match, rank = self.track_branch(points, prediction)
        candidates = self.candidates
        revised = False
        if rival is not None:
            self.counters["n_revision_checks"] += 1
            saved = (
                self.last_pose,
                self.motion,
                self.kmap.local,
                self.kmap.local_views,
                self.speeds,
            )
            counters = dict(self.counters)
            delta = (
                se2.between(self.last_pose, prediction) if self.odometry_predicted else rival.motion
            )
            self.last_pose, self.motion, self.speeds = rival.pose, rival.motion, speeds
            if rival.keyframe is not None:
                self.kmap.local, self.kmap.local_views = self.kmap.build_local(
                    {rival.keyframe: rival.pose}
                )
            prediction_b = se2.compose(rival.pose, delta)
            match_b, rank_b = self.track_branch(points, prediction_b)
            self.counters.update(counters)  # the searches of the branch not taken are not counted
            if rival.rank + rank_b > rival.chosen_rank + rank:
                self.counters["n_revisions"] += 1
                self.revise_previous(rival)
                match, prediction, revised = match_b, prediction_b, True
                candidates = self.candidates
            else:
                (
                    self.last_pose,
                    self.motion,
                    self.kmap.local,
                    self.kmap.local_views,
                    self.speeds,
                ) = saved
        if t.revise_previous and t.mode == "scan2map":
            self.rival_candidate = self.runner_up(match, rank, prediction, candidates)
        return match, prediction, revised

    def runner_up(
        self, match: Match, rank: float, prediction: FloatArray, candidates: list[Match]
    ) -> Rival | None:
        """The best-ranked candidate at least ``rival_min_m`` / ``rival_min_rad`` away from the
        chosen pose and within ``revision_margin`` of its rank, if any."""
        t = self.config.tracking
        best: tuple[float, Match] | None = None
        for c in candidates:
            if not c.icp.success:
                continue
            d = se2.between(match.pose, c.pose)
            if np.hypot(d[0], d[1]) <= t.rival_min_m and abs(d[2]) <= t.rival_min_rad:
                continue
            r = self.rank(c, prediction)
            if r >= rank - t.revision_margin and (best is None or r > best[0]):
                best = (r, c)
        if best is None:
            return None
        r, c = best
        shape = translation_shape(c.icp, t.min_information_ratio)
        return Rival(c.pose.copy(), se2.between(self.last_pose, c.pose), r, rank, shape)

    def revise_previous(self, rival: Rival) -> None:
        """Move the previous scan to its runner-up pose (the branch state is already set)."""
        if rival.keyframe is not None:
            kf = rival.keyframe
            odometry = se2.between(self.kmap.graph.poses[kf - 1], rival.pose)
            self.kmap.graph.replace_last_odometry(odometry, rival.shape)
            self.kmap.version += 1
            self.last_pose = self.kmap.graph.poses[kf].copy()
        else:
            t_scan, kf, _ = self.kmap.track[-1]
            self.kmap.track[-1] = (t_scan, kf, se2.between(self.kmap.graph.poses[kf], rival.pose))

    def match(self, points: FloatArray, prediction: FloatArray) -> Match:
        t = self.config.tracking
        target, frame = self.target_and_frame()
        best: Match | None = None
        if t.fallback != "always":
            # local hypotheses, in order: the prediction, its translation alone, its rotation
            # alone, and no motion. Logs that keep a scan per metre or per turn alternate straight
            # runs and turns on the spot, which defeats a single constant-velocity guess; the
            # first hypothesis whose match is good wins, so a straight corridor (where every
            # along-axis shift fits) keeps the predicted motion rather than stopping.
            slid = False
            for guess in self.hypotheses(prediction, frame):
                m = self.refine(points, target, guess, frame, fallback=False)
                self.candidates.append(m)
                if best is None or self.rank(m, prediction) > self.rank(best, prediction):
                    best = m
                if best.inlier_ratio >= t.good_match_ratio and best.icp.success and not slid:
                    if not t.slide_check_enabled:
                        return best
                    move = se2.between(guess, best.icp.transform)
                    if best is m and np.hypot(move[0], move[1]) <= t.slide_check_m:
                        return best
                    # ICP travelled far from its guess: the guess was wrong, or ICP slid along
                    # a self-similar structure into the wrong minimum; compare with the other
                    # hypotheses and the correlative search before accepting it
                    slid = True
            self.counters["n_slides" if slid else "n_poor_matches"] += 1
        if t.fallback == "never" and best is not None:
            return best
        peaks = self.correlative(points, prediction, target, frame)
        self.candidates += peaks
        alt = max(peaks, key=lambda m: self.rank(m, prediction))  # the first on ties
        if best is None or (
            self.rank(alt, prediction) > self.rank(best, prediction) + t.fallback_margin
        ):
            self.counters["n_fallbacks_used"] += 1
            return alt
        return best

    def rank(self, match: Match, prediction: FloatArray) -> float:
        """How a candidate match compares with the others: its inlier ratio (less
        ``free_space_weight`` times its share of points in seen-through space), less
        ``prior_weight_per_m`` (``odometry_prior_weight_per_m`` with ``use_odometry``) per metre
        of distance from the prediction (rotation counted at
        ``prior_m_per_rad``), so that between near-equal fits the one the motion agrees with
        wins."""
        t = self.config.tracking
        weight = t.odometry_prior_weight_per_m if self.odometry_predicted else t.prior_weight_per_m
        score = match.inlier_ratio - t.free_space_weight * match.conflict_ratio
        if weight is None:
            return score
        d = se2.between(prediction, match.pose)
        dist = float(np.hypot(d[0], d[1])) + t.prior_m_per_rad * abs(float(d[2]))
        return score - weight * dist

    def correlative(
        self, points: FloatArray, prediction: FloatArray, target: TargetCloud, frame: FloatArray
    ) -> list[Match]:
        """The correlative search around the prediction, refined by ICP: its best pose and, with
        ``correlative_peaks`` > 1, the next-best distinct peaks (more than 0.5 m or 0.1 rad from
        those found, scoring at least ``correlative_peak_ratio`` of the best), each refined."""
        t = self.config.tracking
        self.counters["n_fallbacks"] += 1
        # the window spans both "no motion" and the prediction: centred half-way, grown by half the
        # predicted motion (a log that keeps a scan per metre or per turn alternates the two)
        half = 0.5 * se2.between(self.last_pose, prediction)
        centre = se2.between(frame, se2.compose(self.last_pose, half))
        opts = replace(
            t.correlative,
            window_xy_m=t.correlative.window_xy_m + float(np.hypot(half[0], half[1])),
            window_theta_rad=min(np.pi, t.correlative.window_theta_rad + abs(float(half[2]))),
        )
        src = crop(points, np.zeros(3), opts.max_range_m)
        if len(src) < 3:
            src = points
        grid = self.grid_for(target, centre, src, opts)
        coarse = correlative_match(src, grid, centre, opts)
        found = [coarse.transform]
        for _ in range(t.correlative_peaks - 1):
            floor = t.correlative_peak_ratio * coarse.score
            peak = correlative_match(src, grid, centre, opts, min_score=floor, exclude=found)
            if peak.score < floor or peak.score <= 0:
                break
            found.append(peak.transform)
        return [self.refine(points, target, x, frame, fallback=True) for x in found]

    def resolve_degeneracy(self, points: FloatArray, match: Match) -> Match:
        """Motion prior along a direction the scan cannot observe (``drive_or_turn``).

        In a straight corridor every shift along the axis fits the map equally well, so the match
        says nothing about it. A wheeled robot between two kept scans either drove (small turn) or
        turned (large turn): the along-axis translation is then taken from the prior — the
        robot's recent speed (median step length of well-constrained, straight steps) along its
        heading when it drove, zero when it turned — and ICP refines only the observable part.
        """
        t = self.config.tracking
        rel = se2.between(self.last_pose, match.pose)
        shape = translation_shape(match.icp, 1e-12)
        weak = None
        if shape is not None:
            evals, evecs = _eigh(shape)
            if evals[0] < t.degenerate_ratio:
                weak = evecs[:, 0]  # in the scan's frame
        straight = abs(rel[2]) < t.turn_threshold_rad
        if weak is None:
            if straight and match.icp.success:
                self.speeds.append(float(np.hypot(rel[0], rel[1])))
                del self.speeds[: -t.speed_window]
            return match
        self.counters["n_degenerate"] += 1
        if t.motion_prior != "drive_or_turn":
            return match
        speed = float(np.median(self.speeds)) if (straight and self.speeds) else 0.0
        # prior translation in the previous pose's frame: forward along the new heading
        heading = rel[2]
        prior_t = speed * np.array([np.cos(heading), np.sin(heading)])
        weak_prev = se2.rotation(heading) @ weak  # weak axis in the previous pose's frame
        t_new = rel[:2] + weak_prev * float(weak_prev @ (prior_t - rel[:2]))
        guess_world = se2.compose(self.last_pose, np.array([t_new[0], t_new[1], rel[2]]))
        target, frame = self.target_and_frame()
        icp_opts = replace(t.icp, degeneracy_ratio=t.degenerate_ratio)
        remapped = self.refine(
            points, target, se2.between(frame, guess_world), frame, match.fallback, icp_opts
        )
        return remapped if remapped.inlier_ratio >= t.good_match_ratio else match

    def schema_stats(
        self, points: FloatArray, match: Match | None, skipped: bool = False
    ) -> dict[str, Any]:
        """The common stats schema (``adaptive_slam.pipeline.STATS_KEYS``) of one scan; with a
        ``match``, less ``icp_time_ms`` and ``iterations``, which the match record already holds.
        The constrainability score [θ, x, y] and the eigenvalues of H = JᵀJ come from the final
        match's pairs, re-found by one nearest-neighbour query at the registered pose (the matcher
        does not return them): point-to-line pairs for ``gn_p2pl``, point-to-point otherwise. A
        first scan is scored against itself; a skipped one gets zeros. ρ is the ICP's final mean
        correspondence distance (NaN without a registration); healthy = converged and the inlier
        ratio at the good-match threshold."""
        t = self.config.tracking
        out: dict[str, Any] = dict(
            icp_time_ms=0.0,
            compute_cost=0.0,
            residual=float("nan"),
            n_down=len(points),
            n_match=0,
            iterations=0,
            constrainability=np.zeros(3),
            hessian_eigenvalues=np.zeros(3),
            healthy=not skipped,
        )
        if skipped:
            return out
        if match is None:
            target, x = TargetCloud(points, t.icp.normal_neighbours), np.zeros(3)
        else:
            target, x = self.target_and_frame()[0], match.icp.transform  # x: target frame
        if match is not None and match.target is target and match.nearest is not None:
            dist, idx = match.nearest  # refine's query at the same transform and target
        else:
            dist, idx = target.nearest(se2.transform_points(x, points))
        max_d = t.icp.max_correspondence_distance_m
        mask = np.isfinite(dist) if max_d is None else dist <= max_d
        if t.variant == "gn_p2pl":
            normals = target.normals[idx[mask]] @ se2.rotation(float(x[2]))  # rows Rᵀn: sensor
            c, eig = constrainability_and_eigenvalues(points[mask], normals)
        else:
            c, eig = constrainability_and_eigenvalues(p2p_points=points[mask])
        out.update(constrainability=c, hessian_eigenvalues=eig)
        if match is None:
            return out
        icp = match.icp
        for key in ("icp_time_ms", "iterations"):
            del out[key]
        out.update(
            compute_cost=float(len(points) * icp.iterations),
            residual=float(icp.final_error),
            n_match=int(icp.n_correspondences),
            healthy=bool(icp.converged and match.inlier_ratio >= t.good_match_ratio),
        )
        return out

    def hypotheses(self, prediction: FloatArray, frame: FloatArray) -> list[FloatArray]:
        last = self.last_pose
        m = self.motion
        guesses = [prediction]
        if self.config.tracking.use_odometry:
            guesses.append(last)
        elif self.config.tracking.local_hypotheses == "all":
            guesses += [
                se2.compose(last, np.array([m[0], m[1], 0.0])),
                se2.compose(last, np.array([0.0, 0.0, m[2]])),
                last,
            ]
        return [se2.between(frame, g) for g in guesses]

    def refine(
        self,
        points: FloatArray,
        target: TargetCloud,
        initial: FloatArray,
        frame: FloatArray,
        fallback: bool,
        options: IcpOptions | None = None,
    ) -> Match:
        """ICP from ``initial`` (in the target's frame) and the share of points within the inlier
        distance afterwards; the pose is returned in the world frame."""
        t = self.config.tracking
        icp = register(points, target, initial, variant=t.variant, options=options or t.icp)
        nearest = icp.final_nearest  # the last iteration's query, when it was at the transform
        if nearest is None:
            nearest = target.nearest(se2.transform_points(icp.transform, points))
        dist = nearest[0]
        hit = dist <= t.inlier_distance_m
        pose = se2.compose(frame, icp.transform)
        conflict = 0.0
        if target is self.kmap.local and self.kmap.local_views:
            # points near the sensor are mostly people and doors (FHW: 98 of 180 beams under 1 m
            # for two scans); there they lie in every keyframe's free space at the true pose
            far = ~hit & (np.einsum("ij,ij->i", points, points) >= t.free_space_min_range_m**2)
            world = se2.transform_points(pose, points[far])
            seen = seen_through_any(world, self.kmap.local_views, t.free_space_margin_m)
            conflict = float(np.count_nonzero(seen)) / len(points)
        return Match(pose, icp, float(np.mean(hit)), fallback, conflict, nearest, target)

    def grid_for(
        self, target: TargetCloud, centre: FloatArray, src: FloatArray, opts: CorrelativeOptions
    ) -> LikelihoodGrid:
        # the grid spans the target cropped to the scan's actual reach around the window, plus the
        # window: target points beyond it cannot be reached by any source point in any window pose
        reach = float(np.sqrt((src**2).sum(axis=1).max())) + opts.window_xy_m
        pts = crop(target.points, centre, reach)
        if len(pts) < 3:
            pts = target.points
        return LikelihoodGrid(pts, opts, opts.window_xy_m)
