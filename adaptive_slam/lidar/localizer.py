"""The adaptive 3D localization front-end of the racing paper: a pipeline whose Table I
parameters can change before every scan, localizing each scan against a prior map.

One scan, in order (the stage each parameter acts on in brackets):

1. preprocessing — drop non-finite points (counted), keep ranges in [min_range, ``max_range_m``];
2. LOAM feature stage on the rings — edge points (curvature > ``edge_threshold``) and planar
   points (curvature < ``planar_threshold``); the rest is discarded;
3. de-skewing of the kept points to the sweep start with the constant-velocity motion of the last
   scan (per-point times), then voxel downsampling (``voxel_size_m``; edges and planes
   separately so the labels survive) → ``n_down`` points;
4. online submap — the prior map cropped around the predicted pose with radius
   ``max_range_m`` + margin, rebuilt when ``map_update_interval`` scans have passed AND the car
   moved ``keyframe_spacing_m`` since the last rebuild (normals/covariances recomputed: real cost);
5. registration (``max_correspondence_distance_m`` = the local-map search radius,
   ``max_iterations``) by small_gicp's GICP (default; see ``registration`` for why) /
   flatness-gated point-to-plane Gauss–Newton ``p2pl`` / the paper's mixed point-to-plane +
   point-to-point Gauss–Newton / small_gicp's point-to-plane or point-to-point / kiss-icp;
6. constrainability score c from the correspondences at the initial guess (planar points →
   point-to-plane, edge points → point-to-point; formed here, or taken from the ``p2pl_p2p``
   engine's first iteration, which forms exactly these) and the eigenvalues of H = JᵀJ;
7. stats: ρ (mean |point-to-plane residual| at the final pose), ``n_match`` (pairs within the
   search radius), time, compute cost, health.

The initial guess is the constant-velocity prediction from the last two estimates: in degenerate
stretches, where the scan does not constrain the motion along the track, the estimate follows the
guess, and a braking or accelerating car then drifts away from it — the failure mechanism the
adaptive parameters must prevent by keeping more, or more distant, structure.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np
from kiss_icp.voxelization import voxel_down_sample
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from adaptive_slam.config_build import FINITE, NON_NEGATIVE, POSITIVE, at_least, domains, in_range
from adaptive_slam.datasets.pointcloud import PointCloudScan
from adaptive_slam.errors import ConfigError
from adaptive_slam.geometry import se3
from adaptive_slam.lidar.constrainability import (
    compile_score_kernel,
    normal_matrix_unchecked,
    score_from_diagonal_unchecked,
    score_from_nearest_unchecked,
)
from adaptive_slam.lidar.features import extract_features
from adaptive_slam.lidar.prior_map import PriorMap
from adaptive_slam.lidar.registration import RegistrationEngine, Submap, make_engine
from adaptive_slam.pipeline import ParamSpec, StepResult, clamp_params

log = logging.getLogger(__name__)
FloatArray = NDArray[np.float64]

#: Table I parameters (+ max range and iterations): safe admissible range and action step size.
PARAM_SPACE: tuple[ParamSpec, ...] = (
    ParamSpec("voxel_size_m", 0.5, 4.0, 0.25),
    # LOAM curvature is ~2·(column angle) at a 90° corner (≈1e-2 at 1024 columns) and
    # ≈0.8·σ/range on flat ground (features.py measured the distributions)
    ParamSpec("edge_threshold", 2e-3, 5e-2, 1e-3),
    ParamSpec("planar_threshold", 2e-4, 5e-3, 2e-4),
    ParamSpec("max_correspondence_distance_m", 0.5, 3.0, 0.1),
    ParamSpec("map_update_interval", 1, 20, 1, integer=True),
    ParamSpec("keyframe_spacing_m", 0.0, 40.0, 2.0),
    ParamSpec("max_range_m", 20.0, 120.0, 5.0),
    ParamSpec("max_iterations", 3, 30, 1, integer=True),
)


@domains(
    ms_per_point_iter=FINITE,
    ms_per_map_point=FINITE,
    ms_per_raw_point=FINITE,
    ms_fixed=FINITE,
)
@dataclass
class CostModel:
    """Deterministic compute-cost model of one front-end step, in model-milliseconds:
    ``ms_per_point_iter · n_down · iterations + ms_per_map_point · submap points rebuilt +
    ms_per_raw_point · raw points + ms_fixed`` (never below 0).

    Fitted to the measured per-scan time (feature stage, de-skew, downsampling, submap rebuild,
    score, registration) by ``benchmarks/frontend_cost.py`` on three configurations, 600 scans of
    IMS with the default GICP engine on the 2-core development machine: R² = 0.996, 31 / 52 /
    103 ms measured against 32 / 51 / 103 ms modelled (BENCHMARKS.md). The reward's time term
    reads this model, so it is reproducible and sits on the paper's 20 ms budget scale: the
    efficient configuration costs about 1.5 budgets, the conservative one about 5."""

    ms_per_point_iter: float = 5.29e-4
    ms_per_map_point: float = 1.024e-3
    ms_per_raw_point: float = 8.54e-4
    ms_fixed: float = -22.3

    def __call__(self, n_raw: int, n_down: int, iterations: int, n_map_rebuilt: int) -> float:
        cost = (
            self.ms_per_point_iter * n_down * max(iterations, 1)
            + self.ms_per_map_point * n_map_rebuilt
            + self.ms_per_raw_point * n_raw
            + self.ms_fixed
        )
        return max(cost, 0.0)


MOTION_PRIORS = ("constant_velocity", "imu")


@domains(
    min_range_m=NON_NEGATIVE,
    submap_margin_m=NON_NEGATIVE,
    feature_half_window=at_least(1),
    n_low=NON_NEGATIVE,
    residual_jump_factor=POSITIVE,
    num_threads=at_least(1),
    motion_smoothing=in_range(0.0, 1.0, high_open=True),
    score_max_points=NON_NEGATIVE,
    imu_velocity_gain=in_range(0.0, 1.0),
)
@dataclass
class FrontEndConfig:
    """Settings of :class:`AdaptiveLocalizer` that are not adapted online.

    ``params`` holds the initial values of the adaptable parameters (names of
    :data:`PARAM_SPACE`; missing ones take the defaults below)."""

    engine: str = "gicp"
    params: dict[str, float] = field(default_factory=dict)
    min_range_m: float = 2.0
    submap_margin_m: float = 20.0
    feature_half_window: int = 5
    deskew: bool = True
    n_low: int = 200
    residual_jump_factor: float = 3.0
    num_threads: int = 1
    # exponential smoothing of the constant-velocity motion (0: the last inter-scan motion as
    # is). Without it, an estimate error of one scan feeds the next prediction twice over and
    # weakly constrained directions oscillate and diverge in open fields.
    motion_smoothing: float = 0.5
    # the score's correspondences come from at most this many scan points (0: all)
    score_max_points: int = 1000
    # the prediction of the next pose: "constant_velocity" (the smoothed last inter-scan
    # motion; the paper's front-end) or "imu" (the IMU samples since the last scan integrated
    # from the last pose and a velocity estimate — needs the localizer's ``imu`` stream)
    motion_prior: str = "constant_velocity"
    # "imu": share of the registration's correction of the predicted position that is fed
    # back into the velocity estimate each scan (a complementary filter; 0 = IMU dead reckoning)
    imu_velocity_gain: float = 0.3

    def __post_init__(self) -> None:
        if self.motion_prior not in MOTION_PRIORS:
            raise ConfigError(
                f"motion_prior must be one of {', '.join(MOTION_PRIORS)}, got {self.motion_prior!r}"
            )

    cost: CostModel = field(default_factory=CostModel)


class LastScan(NamedTuple):
    """What the last :meth:`AdaptiveLocalizer.step` worked on, in the sensor frame at the sweep
    start (for views and diagnostics; read-only, never copied): ``points`` the scan's points
    after the range crop and de-skewing, ``labels`` their feature class
    (``features.LABEL_*``: 1 edge, 2 planar, 0 neither, −1 undefined), ``source`` the
    downsampled points registered, ``source_is_edge`` their edge label, and ``guess`` the
    initial guess (4×4, sensor → world) at which the score's pairs are formed."""

    points: FloatArray
    labels: NDArray[np.int8]
    source: FloatArray
    source_is_edge: NDArray[np.bool_]
    guess: FloatArray


DEFAULT_PARAMS: dict[str, float] = {
    "voxel_size_m": 1.5,
    "edge_threshold": 5e-3,
    "planar_threshold": 2e-3,
    "max_correspondence_distance_m": 1.0,
    "map_update_interval": 5,
    "keyframe_spacing_m": 10.0,
    "max_range_m": 60.0,
    "max_iterations": 15,
}


class AdaptiveLocalizer:
    """Localization against a :class:`PriorMap` with parameters settable before every scan;
    implements the pipeline protocol. Poses are sensor → world (4×4) at the sweep start.

    ``initial_pose`` is the pose of the first scan given to :meth:`step`; ``initial_velocity``
    the motion over one scan period at that time (4×4, in the sensor frame), used to de-skew the
    first scan and to predict the second."""

    score_dim = 6
    pose_dim = 6

    def __init__(
        self,
        prior_map: PriorMap,
        initial_pose: FloatArray,
        config: FrontEndConfig | None = None,
        initial_velocity: FloatArray | None = None,
        imu: ImuStream | None = None,
        scan_period_s: float = 0.1,
    ) -> None:
        self.config = config or FrontEndConfig()
        if self.config.motion_prior == "imu" and imu is None:
            raise ConfigError("frontend.motion_prior=imu needs an IMU stream (none was given)")
        self.imu = imu
        values = {**DEFAULT_PARAMS, **self.config.params}
        self._params, notes = clamp_params(PARAM_SPACE, values)
        self.clamp_log: list[str] = list(notes)
        self.map = prior_map
        self.engine: RegistrationEngine = make_engine(self.config.engine, self.config.num_threads)
        compile_score_kernel()  # not on the first scan's clock
        self.pose = np.asarray(initial_pose, dtype=np.float64).copy()
        # last inter-scan motion (4×4, in the previous sensor frame); zero motion unless given
        self.delta = np.eye(4) if initial_velocity is None else np.asarray(initial_velocity)
        # "imu" prior: world-frame velocity (m/s) and the last scan's time stamp
        self.velocity = self.pose[:3, :3] @ self.delta[:3, 3] / scan_period_s
        self._last_stamp: float | None = None
        self._submap: Submap | None = None
        self._last_scan: LastScan | None = None
        self._last_features: tuple[FloatArray, NDArray[np.int8]] = (
            np.zeros((0, 3)),
            np.zeros(0, np.int8),
        )
        self._submap_origin = np.full(3, np.inf)
        self._since_update = 10**9
        self._last_rho: float | None = None
        self._rho_history: list[float] = []
        self.counters = {
            "n_scans": 0,
            "n_nonfinite_points": 0,
            "n_empty_scans": 0,
            "n_map_updates": 0,
            "n_unhealthy": 0,
        }

    # --- pipeline protocol ---------------------------------------------------------------------
    @property
    def param_space(self) -> tuple[ParamSpec, ...]:
        """Names, safe ranges and step sizes of the adaptable parameters."""
        return PARAM_SPACE

    @property
    def params(self) -> dict[str, float]:
        """Current parameter values."""
        return dict(self._params)

    def set_params(self, **values: float) -> dict[str, float]:
        """Set parameters, clamped to their safe ranges (out-of-range requests are logged);
        returns the applied values."""
        applied, notes = clamp_params(PARAM_SPACE, values)
        self.clamp_log.extend(notes)
        self._params.update(applied)
        return applied

    def step(self, scan: PointCloudScan) -> StepResult:
        """Localize one scan; returns the pose and the stats record (see module docstring)."""
        start = time.perf_counter()
        p = self._params
        self.counters["n_scans"] += 1
        # the initial pose is the first scan's own pose; afterwards constant velocity or the IMU
        use_imu = self.config.motion_prior == "imu" and self._last_stamp is not None
        v_pred = self.velocity
        if self.counters["n_scans"] == 1:
            prediction = self.pose
        elif use_imu:
            assert self.imu is not None and self._last_stamp is not None
            prediction, v_pred = self.imu.propagate(
                self.pose, self.velocity, self._last_stamp, scan.stamp
            )
            self.delta = se3.between(self.pose, prediction)  # de-skew with the IMU's motion
        else:
            prediction = self.pose @ self.delta
        period = scan.stamp - self._last_stamp if self._last_stamp is not None else 0.0
        self._last_stamp = scan.stamp
        source, is_edge, n_raw = self._preprocess(scan)
        self._last_scan = LastScan(*self._last_features, source, is_edge, prediction)
        stats: dict[str, Any] = {"n_raw": n_raw, "n_down": len(source)}
        n_rebuilt = self._update_submap(prediction)
        if len(source) < 6 or self._submap is None or len(self._submap) < 6:
            # nothing to register (an empty scan, or lost far outside the map): keep the
            # prediction, count it and report it unhealthy
            self.counters["n_empty_scans"] += 1
            self.pose = prediction
            self.velocity = v_pred
            stats.update(self._empty_stats(start))
            return StepResult(self.pose.copy(), stats, skipped=True)
        submap = self._submap
        assert submap is not None
        res = self.engine.align(
            source,
            submap,
            prediction,
            p["max_correspondence_distance_m"],
            int(p["max_iterations"]),
            edge_mask=is_edge,
        )
        pose = _orthonormalized(res.pose)
        if not _is_rigid(pose):
            # a singular system (too few or degenerate pairs) can return a non-rigid matrix:
            # keep the prediction and report the scan as unhealthy
            pose, res.converged = prediction, False
        # ρ and n_match at the final pose first: the score's query of the same scan against the
        # same KD-tree then runs on warm caches, so what it adds is its own work (measured: a
        # third less score time than in the other order, BENCHMARKS.md section 6)
        rho, n_match = self._residual(source, pose, submap)
        # H = Σ JᵀJ of the correspondences at the initial guess: its diagonal is exactly the
        # paper's C^p2pl + C^p2p (so c follows from it) and its eigenvalues are the baseline
        # context. The p2pl_p2p engine (eq. 1 itself) formed it in its first iteration; for the
        # others the pairs are formed here, which is the score's real extra cost.
        t_score = time.perf_counter()
        if res.initial is not None:
            hess = res.initial.hessian
            n_pairs = res.initial.n_plane + res.initial.n_point
            diag_extra = {}
            c = score_from_diagonal_unchecked(np.diag(hess))
            score_ms = 1e3 * (time.perf_counter() - t_score)
        else:
            pts, edge = self._score_points(source, is_edge)
            R = prediction[:3, :3]
            world = pts @ R.T
            world += prediction[:3, 3]
            nearest_2d, sq = submap.tree.batch_knn_search(world, 1, num_threads=submap.num_threads)
            nearest = nearest_2d[:, 0]
            c, _, plane, point = score_from_nearest_unchecked(
                pts,
                edge,
                R,
                sq[:, 0],
                nearest,
                self._params["max_correspondence_distance_m"] ** 2,
                submap.normals,
                submap.normal_ok,
            )
            score_ms = 1e3 * (time.perf_counter() - t_score)
            normals = submap.normals[nearest[plane]] @ R
            hess = normal_matrix_unchecked(pts[plane], normals, pts[point])
            n_pairs = int(plane.sum() + point.sum())
            # diagnostics: the same pairs' point-to-plane part alone, and every matched point
            # with a planar map neighbourhood as point-to-plane whatever its edge label (the
            # view of a plane-metric engine such as GICP)
            diag_extra = _plane_diagnostics(
                pts,
                R,
                sq[:, 0],
                nearest,
                self._params["max_correspondence_distance_m"] ** 2,
                submap,
                plane,
                normals,
            )
        eig = np.linalg.eigvalsh(hess)  # the baseline context, not part of the score's cost
        # diagnostics (not part of the score): the unnormalised diagonal C^tot and each
        # translation axis's information once the other five axes are free (the Schur
        # complement 1 / (H⁻¹)_ii), which sees the coupling the diagonal ignores
        info_t = translation_information(hess)
        iterations = res.iterations if res.iterations >= 0 else int(p["max_iterations"])
        healthy, reason = self._health(n_match, res.converged, rho)
        if use_imu:
            # complementary filter: part of the registration's correction of the predicted
            # position becomes a velocity correction
            if period > 0:
                correction = pose[:3, 3] - prediction[:3, 3]
                self.velocity = v_pred + self.config.imu_velocity_gain * correction / period
            else:
                self.velocity = v_pred
        elif self.counters["n_scans"] > 1:  # the first scan keeps the given initial velocity
            measured = _orthonormalized(se3.inverse(self.pose) @ pose)
            self.delta = _blend(self.delta, measured, 1.0 - self.config.motion_smoothing)
        self.pose = pose
        stats.update(
            icp_time_ms=res.time_ms,
            score_time_ms=score_ms,
            compute_cost=self.config.cost(n_raw, len(source), iterations, n_rebuilt),
            residual=rho,
            n_match=n_match,
            iterations=iterations,
            converged=res.converged,
            constrainability=c,
            hessian_eigenvalues=eig,
            hessian_diagonal=np.diag(hess).copy(),
            translation_information=info_t,
            n_score_pairs=n_pairs,
            **diag_extra,
            healthy=healthy,
            health=reason,
            n_submap=len(submap),
            map_updated=n_rebuilt > 0,
            time_ms=1e3 * (time.perf_counter() - start),
        )
        return StepResult(pose.copy(), stats)

    # --- read-only state of the last step (views, diagnostics) ---------------------------------
    @property
    def last_scan(self) -> LastScan | None:
        """The last stepped scan's points, feature labels, registered points and initial guess
        (``None`` before the first :meth:`step`); see :class:`LastScan`."""
        return self._last_scan

    @property
    def submap(self) -> Submap | None:
        """The current local submap (world frame; the same object until it is rebuilt)."""
        return self._submap

    def score_correspondences(self) -> tuple[FloatArray, FloatArray, FloatArray]:
        """The last scan's score correspondences at its initial guess, sensor frame: planar
        points, their map normals (point-to-plane pairs) and matched edge points
        (point-to-point) — the pairs behind c (empty before the first step or without a
        submap). Costs one nearest-neighbour query of at most ``score_max_points`` points."""
        last, submap = self._last_scan, self._submap
        if last is None or submap is None or len(last.source) == 0 or len(submap) == 0:
            empty = np.zeros((0, 3))
            return empty, empty, empty
        return self._score_correspondences(last.source, last.source_is_edge, last.guess, submap)

    # --- stages ----------------------------------------------------------------------------------
    def _preprocess(self, scan: PointCloudScan) -> tuple[FloatArray, NDArray[np.bool_], int]:
        p = self._params
        pts = scan.points
        finite = np.asarray(np.isfinite(pts).all(axis=1), dtype=bool)
        self.counters["n_nonfinite_points"] += int((~finite).sum())
        finite_pts: FloatArray = np.where(finite[:, None], pts, 0.0)
        rng = np.linalg.norm(finite_pts, axis=1)
        keep = finite & (rng >= self.config.min_range_m) & (rng <= p["max_range_m"])
        scan = scan.select(keep)
        n_raw = len(scan)
        if n_raw == 0:
            self._last_features = (np.zeros((0, 3)), np.zeros(0, np.int8))
            return np.zeros((0, 3)), np.zeros(0, bool), 0
        # the two thresholds adapt independently; a planar threshold above the edge threshold
        # would label a point both, so it is capped at the edge threshold (every point labelled)
        feats = extract_features(
            scan,
            edge_threshold=p["edge_threshold"],
            planar_threshold=min(p["planar_threshold"], p["edge_threshold"]),
            half_window=self.config.feature_half_window,
        )
        pts = scan.points
        if self.config.deskew and scan.times is not None:
            pts = self._deskew(pts, scan.times)
        self._last_features = (pts, feats.labels)
        edges = _voxel(pts[feats.edge_idx], p["voxel_size_m"])
        planes = _voxel(pts[feats.planar_idx], p["voxel_size_m"])
        source = np.concatenate([planes, edges])
        is_edge = np.r_[np.zeros(len(planes), bool), np.ones(len(edges), bool)]
        return source, is_edge, n_raw

    def _deskew(self, pts: FloatArray, times: FloatArray) -> FloatArray:
        """Move each point to the sweep-start frame with the constant-velocity motion of the last
        scan: a point taken τ = t/T into the sweep was seen from pose Exp(τ·ξ) (ξ = log of the
        last inter-scan motion, T its duration ≈ the sweep period)."""
        span = float(times.max()) if len(times) else 0.0
        if span <= 0.0 or np.allclose(self.delta, np.eye(4)):
            return pts
        # points share their firing times (one per column): one rotation per distinct time
        uniq, inverse = np.unique(times, return_inverse=True)
        period = span * (1.0 + 1.0 / len(uniq))
        tau_u = np.clip(uniq / period, 0.0, 1.0)
        rotvec = Rotation.from_matrix(self.delta[:3, :3]).as_rotvec()
        rot = Rotation.from_rotvec(tau_u[:, None] * rotvec).as_matrix()[inverse]
        tau = tau_u[inverse][:, None]
        moved: FloatArray = np.einsum("nij,nj->ni", rot, pts) + tau * self.delta[:3, 3]
        return moved

    def _update_submap(self, prediction: FloatArray) -> int:
        p = self._params
        self._since_update += 1
        moved = float(np.linalg.norm(prediction[:3, 3] - self._submap_origin))
        due = self._since_update >= p["map_update_interval"] and moved >= p["keyframe_spacing_m"]
        if self._submap is not None and not due:
            return 0
        radius = p["max_range_m"] + self.config.submap_margin_m
        index = self.map.crop_index(prediction[:2, 3], radius)
        pts = self.map.points[index]
        self._submap = Submap(
            pts, num_threads=self.config.num_threads, flatness=(self.map.flatness, index)
        )
        self._submap_origin = prediction[:3, 3].copy()
        self._since_update = 0
        self.counters["n_map_updates"] += 1
        return len(pts)

    def _score_points(
        self, source: FloatArray, is_edge: NDArray[np.bool_]
    ) -> tuple[FloatArray, NDArray[np.bool_]]:
        """The scan points the score's correspondences come from: all of them, or an even,
        deterministic subsample of ``score_max_points`` (c is a ratio of sums over pairs, so
        the subsample estimates it without bias and bounds the cost of the extra query)."""
        n_max = self.config.score_max_points
        if n_max and len(source) > n_max:
            keep = np.linspace(0, len(source) - 1, n_max).astype(np.int64)
            return source[keep], is_edge[keep]
        return source, is_edge

    def _score_correspondences(
        self, source: FloatArray, is_edge: NDArray[np.bool_], guess: FloatArray, submap: Submap
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """The score's correspondences of the downsampled scan at the initial guess (before
        optimisation, as the paper computes the score), formed with numpy as the arrays
        ``constrainability_score`` takes: planar points with a valid map normal and their normals
        (point-to-plane), matched edge points (point-to-point), sensor frame. The pipeline forms
        the same pairs in one compiled pass (``score_from_nearest_unchecked``); this is the
        reference it is tested against."""
        source, is_edge = self._score_points(source, is_edge)
        R = guess[:3, :3]
        world = source @ R.T + guess[:3, 3]
        idx, _, plane, point = submap.pairs(
            world, self._params["max_correspondence_distance_m"], is_edge
        )
        return source[plane], submap.normals[idx[plane]] @ R, source[point]

    def _residual(self, source: FloatArray, pose: FloatArray, submap: Submap) -> tuple[float, int]:
        """ρ: mean absolute point-to-plane residual over the pairs within the search radius at
        the final pose, and their number (n_match)."""
        world = se3.transform_points(pose, source)
        idx, ok, _, _ = submap.pairs(world, self._params["max_correspondence_distance_m"])
        if not ok.any():
            return float("nan"), 0
        diff = world[ok] - submap.points[idx[ok]]
        r = np.abs(np.einsum("ij,ij->i", diff, submap.normals[idx[ok]]))
        return float(r.mean()), int(ok.sum())

    def _health(self, n_match: int, converged: bool, rho: float) -> tuple[bool, str]:
        reasons = []
        if n_match < self.config.n_low:
            reasons.append("few_matches")
        if not converged:
            reasons.append("not_converged")
        if not np.isfinite(rho):
            reasons.append("no_residual")
        elif self._rho_history:
            ref = float(np.median(self._rho_history[-20:]))
            if rho > self.config.residual_jump_factor * max(ref, 1e-3):
                reasons.append("residual_jump")
        if np.isfinite(rho):
            self._rho_history.append(rho)
        if reasons:
            self.counters["n_unhealthy"] += 1
        return not reasons, ",".join(reasons) or "ok"

    def _empty_stats(self, start: float) -> dict[str, Any]:
        return {
            "icp_time_ms": 0.0,
            "score_time_ms": 0.0,
            "compute_cost": self.config.cost(0, 0, 0, 0),
            "residual": float("nan"),
            "n_match": 0,
            "iterations": 0,
            "converged": False,
            "constrainability": np.zeros(6),
            "hessian_eigenvalues": np.zeros(6),
            "hessian_diagonal": np.zeros(6),
            "translation_information": np.zeros(3),
            "n_score_pairs": 0,
            "plane_pairs_diagonal": np.zeros(6),
            "all_planar_diagonal": np.zeros(6),
            "all_planar_information": np.zeros(3),
            "n_all_planar": 0,
            "healthy": False,
            "health": "empty_scan",
            "n_submap": 0,
            "map_updated": False,
            "time_ms": 1e3 * (time.perf_counter() - start),
        }


class ImuStream:
    """An IMU's samples (times (K,) s, specific force ``acc`` (K, 3) m/s² and turn rate ``gyro``
    (K, 3) rad/s in the sensor frame, as :class:`adaptive_slam.sim.imu.ImuData` holds them)
    for the ``imu`` motion prior: :meth:`propagate` integrates the samples between two scan
    times from a pose and a world-frame velocity (z up, gravity ``gravity`` m/s²)."""

    def __init__(
        self, times: FloatArray, acc: FloatArray, gyro: FloatArray, gravity: float = 9.81
    ) -> None:
        self.times = np.asarray(times, dtype=np.float64)
        self.acc = np.asarray(acc, dtype=np.float64)
        self.gyro = np.asarray(gyro, dtype=np.float64)
        if not (len(self.times) == len(self.acc) == len(self.gyro)) or len(self.times) < 2:
            raise ConfigError("an IMU stream needs matching times, acc and gyro, >= 2 samples")
        if np.any(np.diff(self.times) <= 0):
            raise ConfigError("IMU sample times must increase strictly")
        self.g = np.array([0.0, 0.0, -gravity])

    @classmethod
    def from_data(cls, data: Any) -> ImuStream:
        """From anything with ``times``, ``acc`` and ``gyro`` (e.g. ``sim.imu.ImuData``)."""
        return cls(data.times, data.acc, data.gyro)

    def propagate(
        self, pose: FloatArray, velocity: FloatArray, t0: float, t1: float
    ) -> tuple[FloatArray, FloatArray]:
        """The pose (4×4) and world velocity (3,) at ``t1`` from those at ``t0``: each sample in
        (t0, t1] holds over the interval that ends at it (zero-order hold), rotation by the gyro,
        position and velocity by the gravity-compensated specific force."""
        R = pose[:3, :3].copy()
        p = pose[:3, 3].copy()
        v = np.asarray(velocity, dtype=np.float64).copy()
        lo = int(np.searchsorted(self.times, t0, side="right"))
        hi = int(np.searchsorted(self.times, t1, side="right"))
        # the sample at or after t1 covers the last piece when t1 falls between samples
        idx = np.arange(lo, min(hi, len(self.times) - 1) + 1)
        ends = np.minimum(self.times[idx], t1)
        dts = np.diff(np.concatenate([[t0], ends]))
        keep = dts > 0
        idx, dts = idx[keep], dts[keep]
        turns = Rotation.from_rotvec(self.gyro[idx] * dts[:, None]).as_matrix()
        for k, dt, turn in zip(idx, dts, turns, strict=True):
            a = R @ self.acc[k] + self.g
            p += v * dt + 0.5 * a * dt * dt
            v += a * dt
            R = R @ turn
        out = np.eye(4)
        out[:3, :3] = R
        out[:3, 3] = p
        return out, v


def _plane_diagnostics(
    pts: FloatArray,
    R: FloatArray,
    sq_dist: FloatArray,
    nearest: NDArray[Any],
    max_sq_dist: float,
    submap: Submap,
    plane: NDArray[np.bool_],
    plane_normals: FloatArray,
) -> dict[str, Any]:
    """Evaluation columns beside the paper's score (not used by any controller): the diagonal
    of the point-to-plane part of the paper's pairs, and the diagonal, translation information
    and pair count when every matched point whose map neighbourhood is planar is a
    point-to-plane pair (edge label ignored)."""
    empty = np.zeros((0, 3))
    h_pl = normal_matrix_unchecked(pts[plane], plane_normals, empty)
    near = np.asarray(nearest, dtype=np.int64)
    all_pl = (sq_dist <= max_sq_dist) & submap.normal_ok[near]
    h_all = normal_matrix_unchecked(pts[all_pl], submap.normals[near[all_pl]] @ R, empty)
    return {
        "plane_pairs_diagonal": np.diag(h_pl).copy(),
        "all_planar_diagonal": np.diag(h_all).copy(),
        "all_planar_information": translation_information(h_all),
        "n_all_planar": int(all_pl.sum()),
    }


def translation_information(hess: FloatArray) -> FloatArray:
    """Information (3,) along each translation axis of a 6×6 normal matrix ordered [θ; t] when
    the other five axes are estimated too: ``1 / (H⁻¹)_ii`` for i = 3, 4, 5 (the Schur
    complement), in the same units as H's translation diagonal; 0 where H is singular."""
    try:
        cov = np.linalg.inv(hess)
    except np.linalg.LinAlgError:
        return np.zeros(3)
    d = np.diag(cov)[3:]
    out = np.zeros(3)
    ok = np.isfinite(d) & (d > 0)
    out[ok] = 1.0 / d[ok]
    return out


def _blend(a: FloatArray, b: FloatArray, weight_b: float) -> FloatArray:
    """Interpolate two motions: translation linearly, rotation along the geodesic."""
    rel = Rotation.from_matrix(a[:3, :3].T @ b[:3, :3]).as_rotvec()
    out = np.eye(4)
    out[:3, :3] = a[:3, :3] @ Rotation.from_rotvec(weight_b * rel).as_matrix()
    out[:3, 3] = (1.0 - weight_b) * a[:3, 3] + weight_b * b[:3, 3]
    return out


def _orthonormalized(pose: FloatArray) -> FloatArray:
    """The pose with its rotation block projected onto SO(3) (SVD), so that rounding in the
    engines and in the chained products never accumulates into a non-rigid matrix."""
    out = np.array(pose, dtype=np.float64)
    if not np.isfinite(out).all():
        return out
    u, _, vt = np.linalg.svd(out[:3, :3])
    if np.linalg.det(u @ vt) < 0:
        return out  # a reflection: left for _is_rigid to reject
    out[:3, :3] = u @ vt
    return out


def _is_rigid(pose: FloatArray) -> bool:
    """Finite with an orthonormal, right-handed rotation block."""
    if not np.isfinite(pose).all():
        return False
    rot = pose[:3, :3]
    return bool(np.allclose(rot.T @ rot, np.eye(3), atol=1e-6) and np.linalg.det(rot) > 0)


def _voxel(points: FloatArray, voxel_m: float) -> FloatArray:
    """kiss-icp's voxel downsampling (one point per voxel, the first one seen)."""
    if len(points) == 0:
        return np.zeros((0, 3))
    return voxel_down_sample(np.ascontiguousarray(points), float(voxel_m))
