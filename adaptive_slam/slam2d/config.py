"""Plain configuration of the 2D ICP SLAM (no Hydra here; the CLI builds these from its config)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from adaptive_slam.config_build import (
    FINITE,
    NON_NEGATIVE,
    POSITIVE,
    UNIT,
    UNIT_OPEN_LOW,
    at_least,
    domains,
)
from adaptive_slam.errors import ConfigError
from adaptive_slam.icp2d.correlative import CorrelativeOptions
from adaptive_slam.icp2d.matchers import IcpOptions
from adaptive_slam.slam2d.filters import MapFilterConfig, ScanFilterConfig
from adaptive_slam.slam2d.occupancy import GridConfig
from adaptive_slam.slam2d.pose_graph import PoseGraphConfig

Mode = Literal["scan2scan", "scan2map"]

#: ``localization.recent_scans``: the last localized scans ICP aligns to with the saved map
#: (chosen on FR079's halves only: 3 / 10 / 30 / 60 / 100 gave 0.164 / 0.152 / 0.118 / 0.062 /
#: 0.057 m mean relations error, against 1.046 m map-only; BENCHMARKS §3, sessions 11 and 12).
RECENT_SCANS = 100


@domains(
    fallback_margin=NON_NEGATIVE,
    inlier_distance_m=POSITIVE,
    min_inlier_ratio=UNIT,
    local_map_keyframes=at_least(1),
    local_map_voxel_m=POSITIVE,
    keyframe_distance_m=NON_NEGATIVE,
    keyframe_angle_rad=NON_NEGATIVE,
    min_information_ratio=UNIT,
    degenerate_ratio=UNIT,
    turn_threshold_rad=NON_NEGATIVE,
    speed_window=at_least(1),
    slide_check_m=NON_NEGATIVE,
    prior_weight_per_m=NON_NEGATIVE,
    odometry_prior_weight_per_m=NON_NEGATIVE,
    prior_m_per_rad=NON_NEGATIVE,
    revision_margin=NON_NEGATIVE,
    rival_min_m=NON_NEGATIVE,
    rival_min_rad=NON_NEGATIVE,
    correlative_peaks=at_least(1),
    correlative_peak_ratio=UNIT_OPEN_LOW,
    free_space_weight=NON_NEGATIVE,
    free_space_margin_m=NON_NEGATIVE,
    free_space_min_range_m=NON_NEGATIVE,
)
@dataclass(frozen=True)
class TrackingConfig:
    """Front-end settings.

    ``variant``: the ICP matcher (``svd``, ``gn_p2p``, ``gn_p2pl``). ``mode``: ``scan2scan`` (the
    paper: align each scan to the previous one) or ``scan2map`` (align to a local map of the last
    ``local_map_keyframes`` keyframes, thinned to ``local_map_voxel_m``, plus the old keyframes
    of ``LoopClosureConfig.track_loop_submaps``). A match is *good* when at
    least ``min_inlier_ratio`` (``None``: 0.9 in scan-to-map, 0.6 in scan-to-scan, where a single
    previous scan overlaps less) of the scan's points lie within ``inlier_distance_m`` of the target
    after alignment; otherwise the correlative matcher searches a window around the prediction and
    ICP refines its result (``fallback="never"`` disables it, ``"always"`` runs it every scan).
    ``use_odometry``: predict with the log's odometry instead of constant velocity (``None``:
    when the log carries odometry, decided by :func:`adaptive_slam.slam2d.run.resolve_odometry`
    — the command's default; :class:`Slam2D` itself reads ``None`` as off). A new keyframe
    is
    taken after ``keyframe_distance_m`` or ``keyframe_angle_rad`` of motion. The odometry edge of a
    keyframe carries the shape of the match's translational information, its weakest direction
    floored at ``min_information_ratio`` of the strongest. A match whose weakest translational
    information is below ``degenerate_ratio`` of the strongest is degenerate (a straight corridor);
    with ``motion_prior="drive_or_turn"`` its unobservable direction comes from the robot's recent
    speed along its heading when it turned less than ``turn_threshold_rad``, and zero otherwise
    (speed: median over the last ``speed_window`` well-constrained straight steps).

    Candidates (the hypotheses' ICP results and the correlative one) are ranked by inlier ratio
    less ``prior_weight_per_m`` per metre of distance from the prediction (a radian counting as
    ``prior_m_per_rad`` metres; ``None``: the ratio alone), so that between near-equal fits — a
    corridor that looks the same a metre on, a scan that overlaps the map little — the one the
    motion agrees with wins. With ``use_odometry`` the prediction is the odometry's, good to a
    few centimetres per metre rather than the metre a constant-velocity guess can miss by, and
    ``odometry_prior_weight_per_m`` replaces ``prior_weight_per_m`` for every scan that the
    odometry predicted. With ``slide_check`` (``None``: on in scan-to-map, off in
    scan-to-scan, where matching one previous scan slides often and the extra searches would
    halve the paper's mode's throughput), a good match whose ICP ended more than
    ``slide_check_m`` from its guess is not taken at once: ICP may have slid along a
    self-similar structure into the wrong minimum, so the other hypotheses and the correlative
    search are ranked against it.

    With ``revise_previous`` (scan-to-map only), a scan whose search found a runner-up — a
    candidate more than ``rival_min_m`` or ``rival_min_rad`` from the chosen pose and ranked
    within ``revision_margin`` of it — keeps it for one scan: the next scan is matched both
    as usual and as if the previous scan had been at the runner-up (the local map with that
    keyframe moved, the motion from it), and the branch whose two ranks sum higher is kept.
    Taking the runner-up replaces the previous keyframe's odometry edge. A scan whose keyframe
    closed a loop is never revised.

    For ambiguous scans (both off by default; BENCHMARKS.md §3, session 8): the correlative
    search refines its ``correlative_peaks`` best distinct peaks (each more than 0.5 m or 0.1 rad
    from the others and scoring at least ``correlative_peak_ratio`` of the best) instead of one.
    In scan-to-map, ``free_space_weight`` lowers a candidate's rank by that weight times the share
    of its points lying where a local-map keyframe saw through: more than ``free_space_margin_m``
    short of that keyframe's beam in the same direction, for points at least
    ``free_space_min_range_m`` from the sensor (nearer ones are mostly people and doors).
    """

    variant: str = "gn_p2pl"
    mode: Mode = "scan2map"
    icp: IcpOptions = field(
        default_factory=lambda: IcpOptions(
            max_iterations=30,
            tolerance=1e-6,
            max_correspondence_distance_m=0.5,
            robust_kernel="huber",
            kernel_scale_m=0.1,
            max_step_m=0.2,
            max_step_rad=0.1,
        )
    )
    correlative: CorrelativeOptions = field(
        default_factory=lambda: CorrelativeOptions(
            window_xy_m=1.6,
            window_theta_rad=float(np.deg2rad(60.0)),
            prior_sigma_xy_m=None,
            prior_sigma_theta_rad=None,
        )
    )
    fallback: Literal["auto", "never", "always"] = "auto"
    fallback_margin: float = 0.0
    local_hypotheses: Literal["prediction", "all"] = "all"
    inlier_distance_m: float = 0.1
    min_inlier_ratio: float | None = None
    use_odometry: bool | None = None
    local_map_keyframes: int = 15
    local_map_voxel_m: float = 0.05
    keyframe_distance_m: float = 0.3
    keyframe_angle_rad: float = 0.26
    min_information_ratio: float = 1e-3
    motion_prior: Literal["constant_velocity", "drive_or_turn"] = "drive_or_turn"
    degenerate_ratio: float = 0.05
    turn_threshold_rad: float = 0.25
    speed_window: int = 20
    slide_check: bool | None = None
    slide_check_m: float = 0.3
    prior_weight_per_m: float | None = 0.05
    odometry_prior_weight_per_m: float | None = 0.3
    prior_m_per_rad: float = 1.0
    revise_previous: bool = False
    revision_margin: float = 0.15
    rival_min_m: float = 0.3
    rival_min_rad: float = 0.05
    correlative_peaks: int = 1
    correlative_peak_ratio: float = 0.9
    free_space_weight: float = 0.0
    free_space_margin_m: float = 0.3
    free_space_min_range_m: float = 1.0

    def __post_init__(self) -> None:
        if self.correlative_peaks < 1:
            raise ConfigError(
                f"slam.tracking.correlative_peaks must be >= 1, got {self.correlative_peaks}"
            )
        if not 0.0 < self.correlative_peak_ratio <= 1.0:
            raise ConfigError(
                "slam.tracking.correlative_peak_ratio must be in (0, 1], got "
                f"{self.correlative_peak_ratio}"
            )
        for name in ("free_space_weight", "free_space_margin_m", "free_space_min_range_m"):
            if getattr(self, name) < 0:
                raise ConfigError(f"slam.tracking.{name} must be >= 0, got {getattr(self, name)}")

    @property
    def good_match_ratio(self) -> float:
        """The effective good-match inlier ratio of the mode."""
        if self.min_inlier_ratio is not None:
            return self.min_inlier_ratio
        return 0.9 if self.mode == "scan2map" else 0.6

    @property
    def slide_check_enabled(self) -> bool:
        """Whether the slide check runs in this mode (see ``slide_check``)."""
        return self.mode == "scan2map" if self.slide_check is None else self.slide_check


@domains(
    search_radius_m=POSITIVE,
    min_separation_keyframes=at_least(1),
    max_candidates=at_least(1),
    submap_half_width=NON_NEGATIVE,
    window_xy_m=POSITIVE,
    window_theta_rad=POSITIVE,
    min_inlier_ratio=UNIT,
    min_correlative_score=UNIT,
    ambiguity_ratio=UNIT,
    attempt_every=at_least(1),
    max_correction_m=NON_NEGATIVE,
    correction_m_per_m=NON_NEGATIVE,
    odometry_correction_m_per_m=NON_NEGATIVE,
    max_correction_rad=NON_NEGATIVE,
    correction_rad_per_m=NON_NEGATIVE,
    max_residual_m=POSITIVE,
    max_residual_rad=POSITIVE,
)
@dataclass(frozen=True)
class LoopClosureConfig:
    """Loop closure (``enabled``: ``None`` = on in scan-to-map mode, off in the paper's scan-to-scan
    mode; true/false forces it): candidates are keyframes at least ``min_separation_keyframes``
    older than the current one and within ``search_radius_m`` of its estimated pose; the nearest
    ``max_candidates`` are verified by correlative search (window ``window_xy_m`` /
    ``window_theta_rad``) and ICP against a submap of the candidate and its ``submap_half_width``
    neighbours on each side, and accepted when the inlier ratio reaches ``min_inlier_ratio`` and the
    correction it implies (measured relative pose against the current estimate) stays within
    ``max_correction_m + correction_m_per_m·d`` and ``max_correction_rad + correction_rad_per_m·d``
    for a path of d metres between the two keyframes; with ``ambiguity_ratio``, a candidate
    whose correlative search also finds a distinct peak (0.5 m or 0.1 rad away) scoring at least
    that share of the best is ambiguous and rejected (``n_loop_ambiguous``). With
    ``tracking.use_odometry``, ``odometry_correction_m_per_m`` replaces ``correction_m_per_m``
    (``None``: the same): with wheel odometry the tracker drifts far less (Intel raw log without
    closures: 0.5 % of the path at the median, 1.6 % at most), and a wider gate lets a closure
    one corridor bay off through (Intel: 1.2–1.7 m corrections over 36–41 m of path, the whole
    relations spread). After optimisation, a closure whose edge the graph still violates by more
    than ``max_residual_m`` / ``max_residual_rad`` is removed again. At
    most one closure is attempted every ``attempt_every`` keyframes. With ``track_loop_submaps``,
    scan-to-map tracking also aligns to the verification submap of every closure whose new keyframe
    is still among the local map's keyframes: on a revisit the scan sees what those old keyframes
    mapped, and the recent keyframes alone can fit a symmetric place equally well at a wrong pose
    (Intel: an 86° wrong fallback match right after a closure, with loop closure otherwise 0.08 m
    ATE)."""

    enabled: bool | None = None
    search_radius_m: float = 5.0
    min_separation_keyframes: int = 30
    max_candidates: int = 2
    submap_half_width: int = 5
    window_xy_m: float = 1.5
    window_theta_rad: float = 0.5
    min_inlier_ratio: float = 0.85
    min_correlative_score: float = 0.5
    ambiguity_ratio: float | None = 0.9
    attempt_every: int = 3
    max_correction_m: float = 0.3
    correction_m_per_m: float = 0.05
    odometry_correction_m_per_m: float | None = 0.01
    max_correction_rad: float = 0.1
    correction_rad_per_m: float = 0.005
    max_residual_m: float = 0.3
    max_residual_rad: float = 0.05
    track_loop_submaps: bool = True


@dataclass(frozen=True)
class Slam2DConfig:
    """Everything the 2D SLAM needs."""

    scan_filter: ScanFilterConfig = field(default_factory=ScanFilterConfig)
    tracking: TrackingConfig = field(default_factory=TrackingConfig)
    map_filter: MapFilterConfig = field(default_factory=MapFilterConfig)
    loop_closure: LoopClosureConfig = field(default_factory=LoopClosureConfig)
    pose_graph: PoseGraphConfig = field(default_factory=PoseGraphConfig)
    grid: GridConfig = field(default_factory=GridConfig)

    @property
    def loop_closure_enabled(self) -> bool:
        """Whether loop closure runs: the explicit setting, else on exactly in scan-to-map."""
        if self.loop_closure.enabled is not None:
            return self.loop_closure.enabled
        return self.tracking.mode == "scan2map"


@domains(
    initial_x_m=FINITE,
    initial_y_m=FINITE,
    initial_theta_rad=FINITE,
    min_inlier_ratio=UNIT,
    recent_scans=NON_NEGATIVE,
    anchor_sigma_xy_m=POSITIVE,
    anchor_sigma_theta_rad=POSITIVE,
)
@dataclass(frozen=True)
class LocalizationConfig:
    """``slam2d --localize-on``: ``map`` is a ``slam2d`` output folder to localize on
    (``None``: map as usual); the log's first scan starts the search at ``[initial_x_m,
    initial_y_m, initial_theta_rad]`` in that map's frame (the mapping run's first scan is the
    origin). With ``global_search`` the initial pose is unknown (a kidnapped robot): the first
    scan is searched over the whole map. A scan whose best match has fewer than
    ``min_inlier_ratio`` of its points on the map keeps its (odometry) prediction: it sees
    mostly what the map lacks, and a match would slide onto what the map has. ICP aligns each
    scan to the map together with the last ``recent_scans`` localized scans (0: the map alone).
    With ``local_slam`` (the default) the log instead runs through the SLAM in the map's frame,
    its keyframes (in memory only) anchored to the saved map by prior factors wherever at least
    ``min_inlier_ratio`` of a keyframe's points match it, with standard deviations
    ``anchor_sigma_xy_m`` / ``anchor_sigma_theta_rad`` (``recent_scans`` unused). See
    :mod:`adaptive_slam.slam2d.localize_map`."""

    @property
    def anchor_sigmas(self) -> tuple[float, float]:
        """(``anchor_sigma_xy_m``, ``anchor_sigma_theta_rad``)."""
        return (self.anchor_sigma_xy_m, self.anchor_sigma_theta_rad)

    map: str | None = None
    initial_x_m: float = 0.0
    initial_y_m: float = 0.0
    initial_theta_rad: float = 0.0
    global_search: bool = False
    min_inlier_ratio: float = 0.5
    recent_scans: int = RECENT_SCANS
    local_slam: bool = True
    anchor_sigma_xy_m: float = 0.5
    anchor_sigma_theta_rad: float = 0.1

    @property
    def initial_pose(self) -> np.ndarray:
        """[x, y, theta] of the first scan's search centre."""
        return np.array([self.initial_x_m, self.initial_y_m, self.initial_theta_rad])


@domains(
    relations_time_offset_s=FINITE,
    relations_time_tolerance_s=POSITIVE,
    snapshot_every=NON_NEGATIVE,
    seed=NON_NEGATIVE,
)
@dataclass(frozen=True)
class Slam2DCommandConfig:
    """The whole configuration of ``adaptive-slam slam2d`` (``conf/slam2d.yaml``): the inputs,
    the output directory, the run's switches and the SLAM itself. Every top-level key is checked
    too, so a misspelt or new key (``+key=1``) stops the command before any work."""

    log: str = "sim:hallway"
    out: str = "outputs/slam2d"
    reference: str | None = None
    relations: str | None = None
    relations_time_offset_s: float = 0.0
    relations_time_tolerance_s: float = 1e-3
    lenient: bool = False
    scan_topic: str = "/scan"
    odom_topic: str = "/odom"
    interpolate_odometry: bool = True
    view: bool = False
    snapshot_every: int = 0
    view_extent: list[float] | None = None
    progress: bool = True
    seed: int = 0
    slam: Slam2DConfig = field(default_factory=Slam2DConfig)
    localization: LocalizationConfig = field(default_factory=LocalizationConfig)
