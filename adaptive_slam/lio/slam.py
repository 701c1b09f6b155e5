"""The LiDAR-inertial SLAM: an IMU-seeded scan-to-local-map front-end feeding a keyframe factor
graph (GTSAM iSAM2) with LiDAR-odometry and loop-closure factors and, as LIO-SAM, a second iSAM2
graph of IMU factors anchored on the LiDAR poses — a LIO-SAM-like baseline.

One sweep (``LioSlam.step``):

1. predict: propagate the last sweep's pose with the IMU (velocity and bias from the IMU
   graph's last node — ``imu_graph="joint"``: the last keyframe's — integrated forward;
   ``use_imu=False``: constant velocity from the last two sweeps), at the sweep start and at
   knots over the sweep;
2. de-skew the sweep with that motion and voxelise it (``features``: only its LOAM-style
   features, as LIO-SAM);
3. register it to the local map (the last keyframes' clouds) from the prediction, with the
   project's engine (``lidar.registration.make_engine``);
4. keyframe decision (a hook: :mod:`adaptive_slam.lio.decisions`); for a keyframe: the keyframe
   graph gets the LiDAR-odometry factor from the previous keyframe and the local map is rebuilt
   (``imu_graph="joint"``: also the ``CombinedImuFactor`` over the preintegrated IMU between
   them, and the optimised pose, velocity and bias feed back into the front-end);
5. loop decision for the keyframe (a hook) on the LIO-SAM radius candidate and the Scan Context
   retrieval; an attempt is verified by registering the keyframe to the candidate's ±25-keyframe
   submap (accepted when converged with fitness ≤ 0.3, PCL's fitness score as LIO-SAM), and an
   accepted loop becomes a between factor whose variance is the fitness;
6. (``imu_graph="separate"``, the default) the IMU graph (LIO-SAM's ``imuPreintegration``) gets
   a node at the sweep: a prior at its LiDAR pose (LIO-SAM's correction noise) and the
   ``CombinedImuFactor`` from the last node; it starts a new window from the last node's
   marginals every ``imu_window`` nodes and after a loop moved the poses.

The first ``imu_init_s`` (1 s) run as the LiDAR-only odometry; then ``_initialise_imu`` solves
gravity and the first velocity from those poses and the preintegrated IMU, levels the poses and
builds the graphs over the sweeps and keyframes so far.

Ground truth never enters this module.
"""

from __future__ import annotations

import time
from collections.abc import Generator
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation, Slerp

from adaptive_slam.datasets.pointcloud import PointCloudScan
from adaptive_slam.errors import ConfigError, RegistrationError
from adaptive_slam.geometry import se3
from adaptive_slam.lidar.features import FeatureConfig
from adaptive_slam.lidar.registration import Submap, make_engine
from adaptive_slam.lio import scan_context as sc
from adaptive_slam.lio.decisions import (
    DecisionLog,
    DecisionRequest,
    Decisions,
    HeuristicDecisions,
    KeyframeCandidate,
    LoopCandidate,
)
from adaptive_slam.lio.frontend import LocalMap, registration_cloud, submap_of, voxel_downsample
from adaptive_slam.lio.graph import BiasPrior, KeyframeGraph, KeyframeState, pose_sigmas
from adaptive_slam.lio.imu import (
    ImuNoiseModel,
    gravity_aligned_rotation,
    predict_poses,
    preintegrate,
    to_bias,
)
from adaptive_slam.sim.imu import ImuData

FloatArray = NDArray[np.float64]

#: Rounds of the second sweep's bootstrap (see ``LioSlam._bootstrap``).
BOOTSTRAP_ITERATIONS = 3

#: Where the IMU factors go (``LioConfig.imu_graph``): "separate", LIO-SAM's design — the
#: keyframe graph holds the LiDAR odometry and the loops, and a second iSAM2 graph over every
#: registered sweep (LIO-SAM's ``imuPreintegration``) holds the IMU factors anchored by priors
#: at the LiDAR poses and gives the prediction its velocity and bias; "joint": one graph with
#: the IMU factors between the keyframes (the first version; BENCHMARKS §12).
IMU_GRAPHS = ("separate", "joint")


class LioSource(Protocol):
    """What the LIO system reads (``datasets.lio_sequence.LioSequence`` and
    ``lio.synthetic.SyntheticLioSequence``): sweep-start ``stamps`` (K,), ``scan(i)`` with
    per-point ``times``, ``imu`` in the LiDAR frame, ``sweep_period_s``."""

    stamps: FloatArray
    sweep_period_s: float
    imu: ImuData

    def scan(self, i: int) -> PointCloudScan: ...


@dataclass(frozen=True)
class LioConfig:
    """Settings of the LIO system (metres, radians, seconds).

    Front-end: ``min_range_m`` / ``max_range_m`` crop each sweep, ``max_columns`` thins its
    columns (``frontend.registration_cloud``); ``features`` (LOAM-style
    edge + planar points; ``None``: all points) voxelised at ``voxel_m`` are registered by
    ``engine`` (a ``make_engine`` name) with ``max_correspondence_m`` and ``max_iterations``
    against the last ``local_map_keyframes`` keyframes, one every ``local_map_density_m`` along
    the path (``frontend.LocalMap.select``), voxelised at ``map_voxel_m`` (rebuilt
    every ``map_every_keyframes`` keyframes and after a loop);
    ``inlier_distance_m`` defines the registration quality. ``bootstrap_correspondence_m``: the
    correspondence distance of the second sweep, registered before any velocity is known.
    Back-end: ``odometry_sigmas`` (rad, m) of the LiDAR-odometry factor; ``imu_noise`` of the
    preintegration (the ADIS16448 densities × 50); ``prior_pose_sigmas`` (roll/pitch, yaw rad,
    translation m) and ``prior_bias_sigmas`` (m/s², rad/s: the IMU's turn-on bias spreads) of
    the first keyframe; ``imu_init_s`` of LiDAR odometry before the IMU initialisation;
    ``gravity`` m/s².

    ``imu_graph`` (``IMU_GRAPHS``): "separate", the default, LIO-SAM's two graphs — chosen on
    the tuning drives 04 and 00's first 1500 sweeps (BENCHMARKS §12 "Session 12"): 0.0137 /
    0.106 m against 0.0104 / 0.128 m for "joint", and no roll / pitch that the IMU can pull
    (the joint graph's failure on the held-out drives); ``correction_sigmas`` (rad, m) its
    pose priors (LIO-SAM's correctionNoise), ``imu_window`` its nodes before a reset (LIO-SAM:
    100). With LOAM features 40 map keyframes rather than 20 gave 00 0.074 against 0.106 m (60:
    0.094; 04 unchanged at 0.014); the IMU densities × 2 / bias walk × 1 (the datasheet's, as
    LIO-SAM) 0.015 / 0.085 m alone, 0.015 / 0.091 m with 40 keyframes, so × 50 stays;
    ``local_map_density_m`` 2 m (LIO-SAM's keyframe density) 0.021 / 0.106 m, so 0 (off).
    ``features`` ``None`` (every point of the thinned columns, voxelised; FAST-LIO2 registers
    raw points too) rather than LIO-SAM's LOAM features: 04 0.0056 / 00 0.034 m with 20 map
    keyframes against 0.0138 / 0.074 m for the features with 40 (all points with 40: 0.0047 /
    0.035 m, at 1.4× the local map's cost; genz-icp 0.052 / 0.057 m); the features, the planar
    threshold raised to 5e-3, 0.015 m on 04 (``adaptive-slam lio --features loam``: LIO-SAM's).

    The joint graph's settings (the first version; they also hold for the separate one where
    not said above) were tuned on drive 04's first 150 and drive 00's first 250 sweeps only
    (BENCHMARKS "LIO back-end"): with the acc-bias prior at 0.05 m/s² or the tilt held loosely
    (0.05 rad) the graph put the first tilt error into the biases and tilted the trajectory (04: ATE
    0.15–0.24 m, against 0.016 m for the LiDAR-only odometry); held tightly, with the
    datasheet's bias spreads, 0.039 m with the IMU densities × 5, and on 00 (turns) 0.086 / 0.048
    / 0.017 / 0.0086 m with × 5 / 10 / 20 / 50 (LiDAR-only 0.014 m): at the datasheet's
    densities the IMU factors outweigh the LiDAR odometry over a keyframe, and the small
    unresolved tilt and bias errors bend the trajectory; at × 50 the IMU smooths the LiDAR's
    along-track jitter instead (LIO-SAM inflates its IMU's densities too). The bias random walk
    is inflated with them: over the whole drives, × 1 / 10 / 50 gave 04 1.80 / 1.18 / 0.008 m
    and 00 0.035 / 0.064 / 0.151 m — a slow along-track divergence on 04's sparse country road
    against the acc bias wandering (0.29 m/s²) in 00's right-angle turn at 4 m/s (sweeps
    425–455); neither is solved, × 50 is kept. The local map rebuilt at every keyframe
    (``map_every_keyframes`` 1, as LIO-SAM) rather than every other one: 04 0.0104 against
    0.0080 m, 00 0.031 against 0.151 m (the lagging map in the turn). ``max_columns`` 512
    (every other of the 1024 columns) on the same sweeps: 0.0096 / 0.0060 m against 0.0086 /
    0.0128 m with every column, at 48–52 ms of CPU a sweep instead of 80–93.

    ``bias_bound_sigmas`` (m/s², rad/s; ``None``: off, the default): a zero-mean bias prior on
    every ``bias_bound_every``-th keyframe (``KeyframeGraph``), meant to stop the acc bias
    absorbing a roll / pitch drift (g·sin(tilt), 5–8 m/s² on held-out drives 02 / 03, BENCHMARKS
    "Held-out drives"). Measured on the tuning drives only (BENCHMARKS "Session 11: bounding the
    accelerometer bias"): at the turn-on spreads (0.02, 1e-3) on every keyframe 00's first 1500
    sweeps 0.072 m against 0.128 m and its first 500 0.015 against 0.019 m, but 04 0.113 against
    0.0104 m; every bound from 0.02 to 1 m/s² (and the random walk × 1 or × 5 instead of × 50)
    left 04 at 0.048–0.18 m, since 04's free bias holds the initialisation's 0.45° tilt error
    rigidly (removed by the alignment) where a restrained one corrects it by bending the
    trajectory. 00's first 1500 sweeps show no tilt drift (≤ 0.36°) with or without it, so the
    drift it targets could not be reproduced on tuning data; it stays off.

    Loops: ``loop_submap_half_width`` keyframes around the candidate, ``loop_fitness_max``
    (PCL's fitness score, m²), verification correspondence distances ``loop_correspondence_m``
    (coarse to fine), ``scan_context`` settings. ``use_imu=False``: LiDAR-only odometry with
    the same front-end (constant-velocity prediction and de-skew, no IMU factors, no loops).
    ``num_threads`` for small_gicp."""

    use_imu: bool = True
    imu_graph: str = "separate"
    correction_sigmas: tuple[float, float] = (0.05, 0.1)
    imu_window: int = 100
    loops: bool = True
    engine: str = "gicp"
    num_threads: int = 1
    min_range_m: float = 2.0
    max_range_m: float = 100.0
    features: FeatureConfig | None = None
    voxel_m: float = 0.5
    max_columns: int | None = 512
    map_voxel_m: float = 0.4
    max_correspondence_m: float = 1.0
    bootstrap_correspondence_m: float = 3.0
    max_iterations: int = 30
    local_map_keyframes: int = 20
    local_map_density_m: float = 0.0
    imu_init_s: float = 1.0
    map_every_keyframes: int = 1
    inlier_distance_m: float = 0.5
    odometry_sigmas: tuple[float, float] = (1e-3, 1e-2)
    prior_pose_sigmas: tuple[float, float, float] = (1e-3, 1e-3, 1e-3)
    prior_bias_sigmas: tuple[float, float] = (0.02, 1e-3)
    bias_bound_sigmas: tuple[float, float] | None = None
    bias_bound_every: int = 1
    imu_noise: ImuNoiseModel = field(
        default_factory=lambda: ImuNoiseModel(inflation=50.0, bias_walk_inflation=50.0)
    )
    gravity: float = 9.81
    loop_submap_half_width: int = 25
    loop_fitness_max: float = 0.3
    loop_correspondence_m: tuple[float, ...] = (5.0, 2.0, 1.0)
    scan_context: sc.ScanContextConfig = field(default_factory=sc.ScanContextConfig)

    def __post_init__(self) -> None:
        positive = (
            "voxel_m",
            "map_voxel_m",
            "max_correspondence_m",
            "bootstrap_correspondence_m",
            "imu_init_s",
            "inlier_distance_m",
            "gravity",
        )
        for key in positive:
            value = getattr(self, key)
            if not (np.isfinite(value) and value > 0):
                raise ConfigError(f"lio.{key}={value!r}: must be a positive number")
        for key in (
            "max_iterations",
            "local_map_keyframes",
            "map_every_keyframes",
            "num_threads",
            "bias_bound_every",
        ):
            if int(getattr(self, key)) < 1:
                raise ConfigError(f"lio.{key}={getattr(self, key)!r}: must be >= 1")
        if self.imu_graph not in IMU_GRAPHS:
            raise ConfigError(
                f"lio.imu_graph={self.imu_graph!r}: must be one of {', '.join(IMU_GRAPHS)}"
            )
        if int(self.imu_window) < 2:
            raise ConfigError(f"lio.imu_window={self.imu_window!r}: must be >= 2")
        if not all(np.isfinite(v) and v > 0 for v in self.correction_sigmas):
            raise ConfigError(
                f"lio.correction_sigmas={self.correction_sigmas!r}: must be two positive numbers"
            )
        if self.bias_bound_sigmas is not None and not all(
            np.isfinite(v) and v > 0 for v in self.bias_bound_sigmas
        ):
            raise ConfigError(
                f"lio.bias_bound_sigmas={self.bias_bound_sigmas!r}: must be two positive "
                "numbers or None"
            )
        if self.max_columns is not None and int(self.max_columns) < 1:
            raise ConfigError(f"lio.max_columns={self.max_columns!r}: must be >= 1 or None")
        if not (np.isfinite(self.local_map_density_m) and self.local_map_density_m >= 0):
            raise ConfigError(f"lio.local_map_density_m={self.local_map_density_m!r}: must be >= 0")
        if not 0 <= self.min_range_m < self.max_range_m:
            raise ConfigError(
                f"lio.min_range_m={self.min_range_m!r}, max_range_m={self.max_range_m!r}: need "
                "0 <= min < max"
            )


@dataclass
class SweepRecord:
    """What the LIO system keeps of one sweep: its ``stamp``, the keyframe it hangs off
    (``keyframe``: its own index for a keyframe) and its pose relative to that keyframe
    (identity for a keyframe), the registration's quality and the step's wall time."""

    stamp: float
    keyframe: int
    relative: FloatArray
    inlier_ratio: float
    fitness_m2: float
    converged: bool
    step_ms: float


@dataclass
class LoopRecord:
    """An attempted loop: ``query`` and ``match`` keyframes, the retrieval that proposed it
    (``source``), the verification's fitness and convergence, whether it was accepted and the
    constraint (match-from-query relative pose, 4 × 4)."""

    query: int
    match: int
    source: str
    fitness_m2: float
    converged: bool
    accepted: bool
    relative: FloatArray


class LioSlam:
    """The LIO system over one sequence's IMU (see the module docstring); call :meth:`step` with
    each sweep in order, then read :meth:`trajectory`."""

    def __init__(
        self,
        imu: ImuData | None,
        config: LioConfig = LioConfig(),
        decisions: Decisions | None = None,
    ) -> None:
        if config.use_imu and imu is None:
            raise ConfigError("lio: use_imu=True needs IMU data")
        self.cfg = config
        self.imu = imu
        self.hooks: Decisions = decisions or HeuristicDecisions()
        self.log = DecisionLog()
        self.engine = make_engine(config.engine, config.num_threads)
        self.params = config.imu_noise.params(config.gravity)
        self.separate = config.use_imu and config.imu_graph == "separate"
        self.graph = KeyframeGraph(
            use_imu=config.use_imu and not self.separate,
            prior_pose_sigmas=config.prior_pose_sigmas,
            prior_acc_bias_sigma=config.prior_bias_sigmas[0],
            prior_gyro_bias_sigma=config.prior_bias_sigmas[1],
            bias_bound_sigmas=config.bias_bound_sigmas,
            bias_bound_every=config.bias_bound_every,
        )
        self.odometry_noise = pose_sigmas(*config.odometry_sigmas)
        # the separate IMU graph (``IMU_GRAPHS``): its window, its last node's state and stamp,
        # a correction to re-anchor it on (after a loop), the states at the keyframes' stamps
        self.correction_noise = pose_sigmas(*config.correction_sigmas)
        self.imu_graph: KeyframeGraph | None = None
        self.imu_state: KeyframeState | None = None
        self.imu_stamp = -np.inf
        self._imu_correction: FloatArray | None = None
        self.kf_imu: dict[float, KeyframeState] = {}
        #: a bias estimate to put on IMU states as a prior factor (the multitask controller's
        #: IMU head; ``None``: none), until changed: ``bias_prior_at`` "window" — on the first
        #: node of each new window of the separate IMU graph (every ``imu_window`` nodes and
        #: after a loop, next to the carried marginal), each keyframe of the joint graph —, or
        #: "node": on every node of the separate graph (BENCHMARKS §13: a prior at every sweep
        #: pins the bias to the head's lagging estimate)
        self.bias_prior: BiasPrior | None = None
        self.bias_prior_at = "window"
        self.local_map = LocalMap(
            config.local_map_keyframes,
            config.map_voxel_m,
            config.num_threads,
            config.local_map_density_m,
        )
        self.scan_db = sc.ScanContextDatabase(config.scan_context)
        self.sweeps: list[SweepRecord] = []
        self.loops: list[LoopRecord] = []
        self.retrieval_ms: list[float] = []
        #: wall time per stage summed over the sweeps (predict, cloud: crop + features +
        #: de-skew + voxels, register, graph, loops, local_map)
        self.stage_ms: dict[str, float] = {}  # the radius search and Scan Context retrieval
        # keyframes: sweep index, stamp, registration cloud (sensor frame), front-end pose
        self.kf_sweep: list[int] = []
        self.kf_stamp: list[float] = []
        self.kf_clouds: list[FloatArray] = []
        self.kf_poses: list[FloatArray] = []  # current estimates (graph), for the local map
        self.kf_state: KeyframeState | None = None
        # with the IMU: False until ``_initialise_imu`` (LiDAR odometry until then)
        self.imu_ready = False
        self.init_gravity_mps2 = float("nan")
        self.init_method = ""  # "fit" or "accelerometer" (see ``_initialise_imu``)
        self.pose: FloatArray | None = None  # last sweep's pose (world from sensor at its start)
        self.prev_pose: FloatArray | None = None
        self.mid: FloatArray | None = None  # last sweep's mid-sweep pose
        self.prev_mid: FloatArray | None = None
        self.prev_stamp = 0.0
        self.last_attempt_stamp = -np.inf
        self._loop_closed = False
        self._pending: tuple[PointCloudScan, FloatArray, FloatArray] | None = None
        self._bootstrap_motion: tuple[FloatArray, FloatArray] = (np.zeros(1), np.eye(4)[None])

    # ----------------------------------------------------------------------------- prediction
    def _knots(self, scan: PointCloudScan) -> FloatArray:
        span = float(np.max(scan.times)) if scan.times is not None and len(scan) else 0.0
        return np.linspace(0.0, max(span, 1e-3), 6)

    def _imu_prediction(self, stamp: float, knots: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Poses at ``stamp + knots`` propagated from the last sweep's pose, with the velocity
        there from the last keyframe's state; the velocity at ``stamp``."""
        assert self.imu is not None and self.pose is not None
        kf, kf_stamp = self.kf_state, self.kf_stamp[-1]
        if self.separate:
            kf, kf_stamp = self.imu_state, self.imu_stamp
        assert kf is not None
        bias = kf.bias()
        # velocity at the last sweep: the anchor's state carried forward by the IMU
        v_prev = kf.velocity
        if self.prev_stamp > kf_stamp:
            pim = preintegrate(self.params, self.imu, kf_stamp, self.prev_stamp, bias)
            v_prev = np.asarray(pim.predict(kf.nav_state(), bias).velocity())
        start = KeyframeState(self.pose, np.asarray(v_prev), kf.acc_bias, kf.gyro_bias)
        poses, vels = predict_poses(
            self.params, self.imu, start.nav_state(), self.prev_stamp, bias, stamp + knots
        )
        return poses, vels[0]

    def _predict(self, scan: PointCloudScan) -> tuple[FloatArray, FloatArray, FloatArray]:
        """The predicted pose at the sweep start, and the de-skew motion (knots, relative
        poses)."""
        knots = self._knots(scan)
        if self.pose is None:  # first sweep: level from the accelerometer, at rest
            rot = np.eye(3)
            if self.imu is not None:
                rot = gravity_aligned_rotation(self.imu, scan.stamp, scan.stamp + knots[-1])
            pose0 = se3.make_pose(rot, np.zeros(3))
            rel = np.repeat(np.eye(4)[None], len(knots), axis=0)
            return pose0, knots, rel
        if self.imu_ready:
            poses, _ = self._imu_prediction(scan.stamp, knots)
            inv0 = se3.inverse(poses[0])
            return poses[0], knots, np.einsum("ij,kjl->kil", inv0, poses)
        # constant velocity from the last two sweeps (LiDAR only, and with the IMU until its
        # initialisation; at rest for the second sweep), the motion between the mid-sweep
        # poses: the start poses carry the de-skew's error back into the velocity, which then
        # oscillates with period 2 (kiss-icp de-skews about the mid-sweep pose for the same
        # reason)
        delta = np.eye(4)
        if self.prev_mid is not None and self.mid is not None:
            delta = se3.between(self.prev_mid, self.mid)
        rate = 1.0 / max(self.prev_stamp - self._stamp_before_prev, 1e-3)
        guess = self.pose @ _scaled(delta, (scan.stamp - self.prev_stamp) * rate)
        rel = np.array([_scaled(delta, t * rate) for t in knots])
        return guess, knots, rel

    _stamp_before_prev = 0.0

    # ------------------------------------------------------------------------------ one sweep
    def _clouds(
        self, scan: PointCloudScan, knots: FloatArray, rel: FloatArray
    ) -> tuple[PointCloudScan, FloatArray]:
        lap = time.perf_counter()
        r = np.linalg.norm(scan.points, axis=1)
        scan = scan.select((r >= self.cfg.min_range_m) & (r <= self.cfg.max_range_m))
        cloud = registration_cloud(
            scan, (knots, rel), self.cfg.features, self.cfg.voxel_m, self.cfg.max_columns
        )
        self._lap("cloud", lap)
        return scan, cloud

    def _lap(self, stage: str, since: float) -> float:
        """Add the time since ``since`` to ``stage_ms[stage]``; the current time."""
        now = time.perf_counter()
        self.stage_ms[stage] = self.stage_ms.get(stage, 0.0) + 1e3 * (now - since)
        return now

    def _register(
        self, source: FloatArray, guess: FloatArray, distance_m: float
    ) -> tuple[FloatArray, float, float, bool, int]:
        submap = self.local_map.submap
        assert submap is not None
        res = self.engine.align(source, submap, guess, distance_m, self.cfg.max_iterations)
        world = source @ res.pose[:3, :3].T + res.pose[:3, 3]
        _, dist = submap.nearest(world)
        inl = dist <= self.cfg.inlier_distance_m
        ratio = float(inl.mean()) if len(dist) else 0.0
        fitness = float(np.mean(dist[inl] ** 2)) if inl.any() else float("inf")
        return res.pose, ratio, fitness, bool(res.converged), int(res.iterations)

    def step(self, scan: PointCloudScan) -> FloatArray:
        """Process one sweep, its decisions taken by the hooks; returns its pose (4, 4, world
        from sensor at the sweep start)."""
        sweep = self.process(scan)
        try:
            request = next(sweep)
            while True:
                request = sweep.send(self.log.ask(self.hooks, request))
        except StopIteration as done:
            pose: FloatArray = done.value
            return pose

    def process(self, scan: PointCloudScan) -> Generator[DecisionRequest, Any, FloatArray]:
        """:meth:`step` as a generator for a controller that takes the decisions itself: it
        yields each :class:`~adaptive_slam.lio.decisions.DecisionRequest` (the keyframe
        decision of the sweep, then the loop decision when it became a keyframe) and is sent
        the answer (``bool`` / ``LoopChoice``; record it with ``log.record``); its return value
        (``StopIteration.value``) is the sweep's pose."""
        start = time.perf_counter()
        guess, knots, rel = self._predict(scan)
        if not (np.isfinite(guess).all() and np.isfinite(rel).all()):
            raise RegistrationError(
                f"lio: the state diverged at sweep {len(self.sweeps)} (t = {scan.stamp:.2f} s): "
                "non-finite prediction"
            )
        self._lap("predict", start)
        kept, clouds = self._clouds(scan, knots, rel)
        if self.pose is None:  # the first sweep is keyframe 0
            self._first(scan.stamp, guess, clouds)
            self._pending = (kept, knots, clouds)
            self.sweeps.append(
                SweepRecord(
                    scan.stamp, 0, np.eye(4), 1.0, 0.0, True, 1e3 * (time.perf_counter() - start)
                )
            )
            return guess
        second = len(self.sweeps) == 1  # registered before any motion is known
        dist = self.cfg.bootstrap_correspondence_m if second else self.cfg.max_correspondence_m
        lap = time.perf_counter()
        pose, ratio, fitness, conv, iters = self._register(clouds, guess, dist)
        self._lap("register", lap)
        if second:
            pose, clouds, ratio, fitness, conv, iters = self._bootstrap(scan, pose)
            knots, rel = self._bootstrap_motion
        self._stamp_before_prev = self.prev_stamp
        self.prev_pose, self.pose, self.prev_stamp = self.pose, pose, scan.stamp
        self.prev_mid, self.mid = self.mid, pose @ _motion_at(knots, rel, 0.5 * knots[-1])
        yield from self._decide_keyframe(scan, pose, clouds, ratio, fitness, conv, iters, start)
        assert self.pose is not None
        if self.separate and self.imu_ready and scan.stamp > self.imu_stamp:
            lap = time.perf_counter()
            self._imu_update(scan.stamp, self.pose)
            self._lap("imu_graph", lap)
            self.sweeps[-1].step_ms = 1e3 * (time.perf_counter() - start)
        return self.pose

    # ------------------------------------------------------------------ the separate IMU graph
    def _new_imu_graph(self, tilt: float, yaw: float, trans: float) -> KeyframeGraph:
        return KeyframeGraph(
            use_imu=True,
            prior_pose_sigmas=(tilt, yaw, trans),
            prior_acc_bias_sigma=self.cfg.prior_bias_sigmas[0],
            prior_gyro_bias_sigma=self.cfg.prior_bias_sigmas[1],
            bias_bound_sigmas=self.cfg.bias_bound_sigmas,
            bias_bound_every=self.cfg.bias_bound_every,
        )

    def _imu_node(self, stamp: float, pose: FloatArray) -> None:
        """One node of the IMU graph at ``stamp``, anchored at the LiDAR ``pose``."""
        assert self.imu is not None and self.imu_graph is not None and self.imu_state is not None
        bias = self.imu_state.bias()
        pim = preintegrate(self.params, self.imu, self.imu_stamp, stamp, bias)
        nav = pim.predict(self.imu_state.nav_state(), bias)
        guess = KeyframeState(
            pose, np.asarray(nav.velocity()), self.imu_state.acc_bias, self.imu_state.gyro_bias
        )
        every = self.bias_prior_at == "node"
        n = self.imu_graph.add_anchored(
            guess, self.correction_noise, pim, self.bias_prior if every else None
        )
        self.imu_state, self.imu_stamp = self.imu_graph.state(n), stamp
        if self.kf_stamp and stamp == self.kf_stamp[-1]:
            self.kf_imu[stamp] = self.imu_state

    def _imu_update(self, stamp: float, pose: FloatArray) -> None:
        """The sweep's node; first a new window when the last is full (LIO-SAM resets its IMU
        graph every 100 nodes) or after a loop moved the poses: its first node is the last
        one's state (moved by the loop's correction) with the last one's velocity and bias
        marginals as priors, the pose held at the correction noise."""
        assert self.imu_graph is not None and self.imu_state is not None
        if self.imu_graph.n_keyframes >= self.cfg.imu_window or self._imu_correction is not None:
            last = self.imu_state
            v_noise, b_noise = self.imu_graph.marginal_noise(self.imu_graph.n_keyframes - 1)
            move = np.eye(4) if self._imu_correction is None else self._imu_correction
            first = KeyframeState(
                move @ last.pose, move[:3, :3] @ last.velocity, last.acc_bias, last.gyro_bias
            )
            rot, trans = self.cfg.correction_sigmas
            self.imu_graph = self._new_imu_graph(rot, rot, trans)
            prior = self.bias_prior if self.bias_prior_at == "window" else None
            self.imu_graph.add_first(first, v_noise, b_noise, prior)
            self.imu_state, self._imu_correction = self.imu_graph.state(0), None
        self._imu_node(stamp, pose)

    def _first(self, stamp: float, pose: FloatArray, clouds: FloatArray) -> None:
        self.pose, self.prev_stamp = pose, stamp
        self._stamp_before_prev = stamp
        self.kf_sweep.append(0)
        self.kf_stamp.append(stamp)
        self.kf_clouds.append(clouds)
        self.kf_poses.append(pose)
        self.scan_db.add(clouds)
        self.local_map.rebuild(self.kf_clouds, np.array(self.kf_poses))

    def _bootstrap(
        self, scan: PointCloudScan, pose1: FloatArray
    ) -> tuple[FloatArray, FloatArray, float, float, bool, int]:
        """The second sweep, registered before any motion was known: the first motion from the
        two sweeps' registration, both sweeps de-skewed again with it, the map rebuilt and the
        second registered again, ``BOOTSTRAP_ITERATIONS`` times."""
        assert self._pending is not None and self.pose is not None
        first, knots0, _ = self._pending
        pose0, t0 = self.kf_poses[0], self.kf_stamp[0]
        dt = max(scan.stamp - t0, 1e-3)
        result = (pose1, self.kf_clouds[0], 0.0, float("inf"), False, 0)
        for _ in range(BOOTSTRAP_ITERATIONS):
            delta = se3.between(pose0, pose1)
            rel0 = np.array([_scaled(delta, t / dt) for t in knots0])
            _, clouds0 = self._clouds(first, knots0, rel0)
            self.kf_clouds[0] = clouds0
            self.local_map.rebuild(self.kf_clouds, np.array(self.kf_poses))
            self.prev_pose, self.pose = pose0, pose1  # the motion the prediction extrapolates
            self.prev_mid, self.mid = pose0, pose1
            self._stamp_before_prev, self.prev_stamp = t0, scan.stamp
            _, knots, rel = self._predict(scan)
            _, clouds = self._clouds(scan, knots, rel)
            result = (clouds, *self._register(clouds, pose1, self.cfg.max_correspondence_m))
            pose1 = result[1]
            self._bootstrap_motion = (knots, rel)
        self.prev_pose, self.pose, self.prev_stamp = None, pose0, t0
        self.mid = pose0 @ _motion_at(knots0, rel0, 0.5 * knots0[-1])
        self.scan_db = sc.ScanContextDatabase(self.cfg.scan_context)
        self.scan_db.add(self.kf_clouds[0])
        self._pending = None
        clouds, pose, ratio, fitness, conv, iters = result
        return pose, clouds, ratio, fitness, conv, iters

    # ---------------------------------------------------------------------------- keyframes
    def _decide_keyframe(
        self,
        scan: PointCloudScan,
        pose: FloatArray,
        clouds: FloatArray,
        ratio: float,
        fitness: float,
        conv: bool,
        iters: int,
        start: float,
    ) -> Generator[DecisionRequest, Any, None]:
        hook_start = time.perf_counter()
        k_prev = len(self.kf_sweep) - 1
        anchor = self.kf_poses[k_prev]
        delta = se3.between(anchor, pose)
        dt = scan.stamp - self.kf_stamp[k_prev]
        speed = (
            float(np.linalg.norm(se3.between(self.prev_pose, pose)[:3, 3]))
            / max(scan.stamp - self._stamp_before_prev, 1e-3)
            if self.prev_pose is not None
            else 0.0
        )
        candidate = KeyframeCandidate(
            sweep=len(self.sweeps),
            stamp=scan.stamp,
            delta_translation_m=float(np.linalg.norm(delta[:3, 3])),
            delta_rotation_rad=se3.rotation_error_rad(np.eye(4), delta),
            time_since_keyframe_s=dt,
            speed_mps=speed,
            inlier_ratio=ratio,
            fitness_m2=fitness,
            converged=conv,
            iterations=iters,
            n_keyframes=len(self.kf_poses),
            n_factors=self.graph.n_factors,
            last_optimisation_ms=self.graph.last_update_ms
            + (self.imu_graph.last_update_ms if self.imu_graph is not None else 0.0),
            loop_attempts=len(self.loops),
        )
        if not (yield DecisionRequest(candidate, hook_start)):
            self.sweeps.append(
                SweepRecord(
                    scan.stamp,
                    k_prev,
                    delta,
                    ratio,
                    fitness,
                    conv,
                    1e3 * (time.perf_counter() - start),
                )
            )
            return
        lap = time.perf_counter()
        k = self._add_keyframe(scan.stamp, pose, delta, clouds)
        if (
            self.cfg.use_imu
            and not self.imu_ready
            and scan.stamp - self.kf_stamp[0] >= self.cfg.imu_init_s
        ):
            self._initialise_imu()
        lap = self._lap("graph", lap)
        if self.imu_ready and self.cfg.use_imu and self.cfg.loops:
            yield from self._detect_loop(k, scan.stamp, clouds)
            lap = self._lap("loops", lap)
        self.pose = self.kf_poses[k]
        if k % self.cfg.map_every_keyframes == 0 or self._loop_closed:
            self.local_map.rebuild(self.kf_clouds, np.array(self.kf_poses))
            self._loop_closed = False
        self._lap("local_map", lap)
        self.sweeps.append(
            SweepRecord(
                scan.stamp, k, np.eye(4), ratio, fitness, conv, 1e3 * (time.perf_counter() - start)
            )
        )

    def _add_keyframe(
        self, stamp: float, pose: FloatArray, odometry: FloatArray, clouds: FloatArray
    ) -> int:
        pim = None
        guess = KeyframeState(pose, np.zeros(3), np.zeros(3), np.zeros(3))
        if not self.imu_ready:  # LiDAR only, or the IMU's initialisation: front-end poses
            self.kf_sweep.append(len(self.sweeps))
            self.kf_stamp.append(stamp)
            self.kf_clouds.append(clouds)
            self.scan_db.add(clouds)
            self.kf_poses.append(pose)
            return len(self.kf_poses) - 1
        if self.cfg.use_imu and not self.separate:
            assert self.kf_state is not None and self.imu is not None
            pim = preintegrate(
                self.params, self.imu, self.kf_stamp[-1], stamp, self.kf_state.bias()
            )
            nav = pim.predict(self.kf_state.nav_state(), self.kf_state.bias())
            guess = KeyframeState(
                pose, np.asarray(nav.velocity()), self.kf_state.acc_bias, self.kf_state.gyro_bias
            )
        k = self.graph.add_keyframe(
            guess, odometry, self.odometry_noise, pim, self.bias_prior if pim is not None else None
        )
        self.kf_sweep.append(len(self.sweeps))
        self.kf_stamp.append(stamp)
        self.kf_clouds.append(clouds)
        self.scan_db.add(clouds)
        if not self.separate:
            self.kf_state = self.graph.state(k)
        self.kf_poses.append(self.graph.state(k).pose)
        self.kf_poses[k - 1] = self.graph.state(k - 1).pose
        return k

    def _initialise_imu(self) -> None:
        """LiDAR-inertial initialisation: gravity and the first velocity from the first
        ``imu_init_s`` of LiDAR odometry, then the graph over the keyframes so far.

        With the LiDAR-odometry poses ``p_i, R_0`` of the sweeps and the IMU preintegrated from
        the first sweep (zero bias), ``p_i − p_0 − R_0 Δp_0i = δ + v_0 Δt_i + ½ g Δt_i²`` is
        linear in an offset ``δ``, the first velocity ``v_0`` and gravity ``g`` (in the odometry
        frame); least squares over the sweeps gives them, and every pose is turned by the
        rotation that takes ``g`` to −z. ``δ`` takes up the error of the first sweep pair,
        registered before any motion was known (14 cm along the track on drive 04, which
        without it tilted ``g`` by 3.5°); the accelerometer's levelling alone was 2° off there
        (the car accelerates from the first sweep), which the graph then put into the biases.
        When the odometry was too poor for the fit (``|g|`` more than 5 % from ``gravity``, or
        ``g`` more than 2° from :func:`accelerometer_gravity`: the accelerometer's mean specific
        force less the odometry's mean acceleration over the window), the latter levels the
        poses instead (``init_method``)."""
        assert self.imu is not None
        stamps = np.array([r.stamp for r in self.sweeps] + [self.kf_stamp[-1]])
        poses = [self.kf_poses[r.keyframe] @ r.relative for r in self.sweeps]
        poses.append(self.kf_poses[-1])
        t0, p0, r0 = stamps[0], poses[0][:3, 3], poses[0][:3, :3]
        zero = to_bias(np.zeros(3), np.zeros(3))
        rows, rhs = [], []
        for t, pose in zip(stamps[1:], poses[1:], strict=True):
            dt = t - t0
            dp = np.asarray(preintegrate(self.params, self.imu, t0, t, zero).deltaPij())
            rows.append(np.hstack([np.eye(3), dt * np.eye(3), 0.5 * dt**2 * np.eye(3)]))
            rhs.append(pose[:3, 3] - p0 - r0 @ dp)
        sol = np.linalg.lstsq(np.vstack(rows), np.concatenate(rhs), rcond=None)[0]
        v0, g = sol[3:6], sol[6:]
        self.init_gravity_mps2 = float(np.linalg.norm(g))
        # the fallback when the LiDAR odometry was too poor for the fit: the accelerometer's
        # mean specific force, less the mean acceleration the odometry shows
        level, v_start = accelerometer_gravity(stamps, poses, self.imu.times, self.imu.acc)
        cos = float(g @ level) / (np.linalg.norm(g) * np.linalg.norm(level) + 1e-12)
        tilt_deg = float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))
        plausible = abs(self.init_gravity_mps2 - self.cfg.gravity) < 0.05 * self.cfg.gravity
        self.init_method = "fit" if plausible and tilt_deg <= 2.0 else "accelerometer"
        if self.init_method == "accelerometer":
            g, v0 = level, v_start
        turn = Rotation.align_vectors([[0.0, 0.0, -1.0]], [g / np.linalg.norm(g)])[0]
        c = se3.make_pose(turn.as_matrix(), np.zeros(3))
        self.kf_poses = [c @ p for p in self.kf_poses]
        self.pose = c @ self.pose if self.pose is not None else None
        self.prev_pose = c @ self.prev_pose if self.prev_pose is not None else None
        self.mid = c @ self.mid if self.mid is not None else None
        self.prev_mid = c @ self.prev_mid if self.prev_mid is not None else None
        state = KeyframeState(self.kf_poses[0], turn.apply(v0), np.zeros(3), np.zeros(3))
        self.imu_ready = True
        if self.separate:
            self._initialise_separate(state, stamps, [c @ p for p in poses])
            return
        self.graph.add_first(state)
        self.kf_state = self.graph.state(0)
        for k in range(1, len(self.kf_poses)):
            pim = preintegrate(
                self.params, self.imu, self.kf_stamp[k - 1], self.kf_stamp[k], self.kf_state.bias()
            )
            nav = pim.predict(self.kf_state.nav_state(), self.kf_state.bias())
            guess = KeyframeState(
                self.kf_poses[k], np.asarray(nav.velocity()), np.zeros(3), np.zeros(3)
            )
            odometry = se3.between(self.kf_poses[k - 1], self.kf_poses[k])
            self.graph.add_keyframe(guess, odometry, self.odometry_noise, pim)
            self.kf_state = self.graph.state(k)
        self.kf_poses = list(self.graph.poses())
        self._loop_closed = True  # rebuild the local map from the new poses

    def _initialise_separate(
        self, first: KeyframeState, stamps: FloatArray, poses: list[FloatArray]
    ) -> None:
        """The separate graphs over the initialisation window: the keyframe graph on the
        (levelled) LiDAR-odometry poses, the IMU graph over every sweep of the window from
        ``first`` (the first sweep's levelled pose and fitted velocity, zero bias)."""
        zero = np.zeros(3)
        self.graph.add_first(KeyframeState(self.kf_poses[0], zero, zero, zero))
        for k in range(1, len(self.kf_poses)):
            odometry = se3.between(self.kf_poses[k - 1], self.kf_poses[k])
            guess = KeyframeState(self.kf_poses[k], zero, zero, zero)
            self.graph.add_keyframe(guess, odometry, self.odometry_noise, None)
        self.kf_poses = list(self.graph.poses())
        tilt, yaw, trans = self.cfg.prior_pose_sigmas
        self.imu_graph = self._new_imu_graph(tilt, yaw, trans)
        self.imu_graph.add_first(first)
        self.imu_state, self.imu_stamp = self.imu_graph.state(0), float(stamps[0])
        self.kf_imu = {float(stamps[0]): self.imu_state}
        keyframe_stamps = set(self.kf_stamp)
        for t, pose in zip(stamps[1:], poses[1:], strict=True):
            self._imu_node(float(t), pose)
            if float(t) in keyframe_stamps:
                self.kf_imu[float(t)] = self.imu_state
        self._loop_closed = True  # rebuild the local map from the new poses

    # -------------------------------------------------------------------------------- loops
    def _detect_loop(
        self, k: int, stamp: float, clouds: FloatArray
    ) -> Generator[DecisionRequest, Any, None]:
        retrieval_start = time.perf_counter()
        cfg = self.cfg
        positions = np.array([p[:3, 3] for p in self.kf_poses])
        gaps = stamp - np.array(self.kf_stamp)
        old = gaps >= 0.0
        old[k] = False
        dist = np.linalg.norm(positions - positions[k], axis=1)
        heuristic = self.hooks if isinstance(self.hooks, HeuristicDecisions) else None
        min_gap = heuristic.min_time_gap_s if heuristic else HeuristicDecisions.min_time_gap_s
        eligible = old & (gaps >= min_gap)
        r_idx = int(np.argmin(np.where(eligible, dist, np.inf))) if eligible.any() else -1
        ret = self.scan_db.query(self.scan_db.descriptors[k], eligible)
        hook_start = time.perf_counter()
        self.retrieval_ms.append(1e3 * (hook_start - retrieval_start))
        candidate = LoopCandidate(
            keyframe=k,
            sweep=len(self.sweeps),
            stamp=stamp,
            radius_index=r_idx,
            radius_distance_m=float(dist[r_idx]) if r_idx >= 0 else float("inf"),
            radius_time_gap_s=float(gaps[r_idx]) if r_idx >= 0 else 0.0,
            sc_index=ret.index,
            sc_distance=ret.distance,
            sc_yaw_rad=ret.yaw,
            sc_time_gap_s=float(gaps[ret.index]) if ret.index >= 0 else 0.0,
            sc_distance_m=float(dist[ret.index]) if ret.index >= 0 else float("inf"),
            time_since_attempt_s=stamp - self.last_attempt_stamp,
            n_keyframes=len(self.kf_poses),
            n_factors=self.graph.n_factors,
            loop_attempts=len(self.loops),
            loops_accepted=sum(lp.accepted for lp in self.loops),
        )
        choice = yield DecisionRequest(candidate, hook_start)
        if choice not in ("none", "radius", "scan_context"):
            raise ValueError(f"a loop decision of {choice!r}: use none, radius or scan_context")
        if choice == "none":
            return
        self.last_attempt_stamp = stamp
        match = r_idx if choice == "radius" else ret.index
        guess = self.kf_poses[k].copy()
        if choice == "scan_context":  # the match's place, turned by the retrieved yaw
            guess = self.kf_poses[match] @ se3.make_pose(_rz(ret.yaw), np.zeros(3))
        target = submap_of(
            self.kf_clouds,
            np.array(self.kf_poses),
            match,
            cfg.loop_submap_half_width,
            cfg.map_voxel_m,
            cfg.num_threads,
        )
        pose, fitness, converged = self._verify(clouds, target, guess)
        accepted = converged and fitness <= cfg.loop_fitness_max
        relative = se3.between(self.kf_poses[match], pose)
        self.loops.append(LoopRecord(k, match, choice, fitness, converged, accepted, relative))
        self.log.verified(
            loop_match=match,
            loop_fitness_m2=fitness,
            loop_converged=int(converged),
            loop_accepted=int(accepted),
        )
        if accepted:
            before = self.kf_poses[k]
            self.graph.add_loop(match, k, relative, fitness)
            self.kf_poses = list(self.graph.poses())
            if self.separate:  # re-anchor the IMU graph on the moved poses
                self._imu_correction = self.kf_poses[k] @ se3.inverse(before)
            else:
                self.kf_state = self.graph.state(k)
            self._loop_closed = True

    def _verify(
        self, source: FloatArray, target: Submap, guess: FloatArray
    ) -> tuple[FloatArray, float, bool]:
        """Coarse-to-fine registration of a keyframe to a loop submap; PCL's fitness score (mean
        squared distance of every source point to its nearest target point, as LIO-SAM's
        ``getFitnessScore``) and the last stage's convergence."""
        pose, converged = guess, False
        for d in self.cfg.loop_correspondence_m:
            res = self.engine.align(source, target, pose, d, 2 * self.cfg.max_iterations)
            pose, converged = res.pose, bool(res.converged)
        _, dist = target.nearest(source @ pose[:3, :3].T + pose[:3, 3])
        return pose, float(np.mean(dist**2)) if len(dist) else float("inf"), converged

    # ------------------------------------------------------------------------------- output
    def bias_estimate(self) -> FloatArray | None:
        """The back-end's current IMU bias (6,: acc, gyro): the IMU graph's last node (the
        joint graph's last keyframe); ``None`` before the IMU's initialisation."""
        state = self.imu_state if self.separate else self.kf_state
        if not self.imu_ready or state is None:
            return None
        return np.concatenate([state.acc_bias, state.gyro_bias])

    def keyframe_poses(self) -> FloatArray:
        """Keyframe poses (K, 4, 4): the graph's estimates once the IMU is initialised, the
        front-end's before (and in LiDAR-only odometry)."""
        if self.imu_ready and self.graph.n_keyframes == len(self.kf_poses):
            return self.graph.poses()
        return np.array(self.kf_poses)

    def trajectory(self) -> tuple[FloatArray, FloatArray]:
        """Stamps (K,) and poses (K, 4, 4) of every sweep: each keyframe at its optimised pose,
        each other sweep at its keyframe's optimised pose composed with its odometry."""
        kf = self.keyframe_poses()
        poses = np.array([kf[s.keyframe] @ s.relative for s in self.sweeps])
        return np.array([s.stamp for s in self.sweeps]), poses

    def keyframe_table(self) -> list[dict[str, Any]]:
        """One dict per keyframe: index, sweep, stamp, pose and (once the IMU is initialised)
        the optimised velocity and biases (empty before, and in LiDAR-only odometry)."""
        rows: list[dict[str, Any]] = []
        for k, pose in enumerate(self.keyframe_poses()):
            x, y, z = pose[:3, 3]
            q = _quat_xyzw(pose)
            row: dict[str, Any] = {
                "keyframe": k,
                "sweep": self.kf_sweep[k],
                "stamp": self.kf_stamp[k],
                "x": x,
                "y": y,
                "z": z,
                "qx": q[0],
                "qy": q[1],
                "qz": q[2],
                "qw": q[3],
            }
            st = None
            if self.separate:
                st = self.kf_imu.get(float(self.kf_stamp[k]))
            elif self.imu_ready:
                st = self.graph.state(k)
            if st is not None:
                row.update(
                    {
                        "vx": st.velocity[0],
                        "vy": st.velocity[1],
                        "vz": st.velocity[2],
                        "ba_x": st.acc_bias[0],
                        "ba_y": st.acc_bias[1],
                        "ba_z": st.acc_bias[2],
                        "bg_x": st.gyro_bias[0],
                        "bg_y": st.gyro_bias[1],
                        "bg_z": st.gyro_bias[2],
                    }
                )
            rows.append(row)
        return rows

    def map_points(self, voxel_m: float = 0.4) -> FloatArray:
        """The map: every keyframe's registration cloud at its optimised pose, voxelised."""
        poses = self.keyframe_poses()
        world = [c @ p[:3, :3].T + p[:3, 3] for c, p in zip(self.kf_clouds, poses, strict=True)]
        return voxel_downsample(np.concatenate(world), voxel_m) if world else np.zeros((0, 3))


def accelerometer_gravity(
    stamps: FloatArray,
    poses: list[FloatArray],
    imu_times: FloatArray,
    imu_acc: FloatArray,
) -> tuple[FloatArray, FloatArray]:
    """Gravity (3,) in the odometry frame from the accelerometer over a window of odometry
    ``poses`` (world from IMU/LiDAR) at ``stamps``, and the velocity at the first stamp.

    The accelerometer measures ``f = Rᵀ (a − g)``, so ``g = mean(a) − mean(R f)``; the mean
    acceleration (the change of velocity over the window) and the first velocity come from a
    cubic fitted to the odometry's positions over the window. On 1 s windows of a simulated
    drive with turns and speed changes (``tests/test_lio.py``) the result is 0.35° off at the
    median and 2.6° at worst (a curve's entry), against 7.2° / 17.7° for the mean specific
    force alone, the first version's fallback (01's start: 14°)."""
    sel = (imu_times >= stamps[0]) & (imu_times <= stamps[-1])
    # the attitude at each IMU sample, interpolated between the odometry's (holding the last
    # one instead misses up to 1° in a turn)
    rot = Slerp(stamps, Rotation.from_matrix(np.array([p[:3, :3] for p in poses])))(
        imu_times[sel]
    ).as_matrix()
    specific = np.einsum("kij,kj->i", rot, imu_acc[sel]) / max(int(sel.sum()), 1)
    pos = np.array([p[:3, 3] for p in poses])
    dt = np.asarray(stamps, float) - float(stamps[0])
    if len(dt) < 3 or dt[-1] < 1e-3:
        return -specific, np.zeros(3)
    span = float(dt[-1])
    if len(dt) < 4:
        design = np.column_stack([np.ones_like(dt), dt, 0.5 * dt**2])
        coef = np.linalg.lstsq(design, pos, rcond=None)[0]
        return coef[2] - specific, coef[1]
    design = np.column_stack([np.ones_like(dt), dt, dt**2, dt**3])
    coef = np.linalg.lstsq(design, pos, rcond=None)[0]
    mean_accel = 2.0 * coef[2] + 3.0 * coef[3] * span  # (v(T) − v(0)) / T of the cubic
    return mean_accel - specific, coef[1]


def _rz(yaw: float) -> FloatArray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _motion_at(knots: FloatArray, relative: FloatArray, t: float) -> FloatArray:
    """The de-skew motion (knots, relative poses) interpolated at time ``t``."""
    from adaptive_slam.lio.frontend import deskew

    frame = np.vstack([np.zeros(3), np.eye(3)])  # origin and the axes' tips
    moved = deskew(frame, np.full(4, t), knots, relative)
    return se3.make_pose((moved[1:] - moved[0]).T, moved[0])


def _scaled(delta: FloatArray, fraction: float) -> FloatArray:
    """``fraction`` of a relative motion: the rotation vector and the translation scaled (the
    constant-velocity model kiss-icp de-skews with)."""
    from scipy.spatial.transform import Rotation

    rotvec = Rotation.from_matrix(delta[:3, :3]).as_rotvec()
    return se3.make_pose(
        Rotation.from_rotvec(fraction * rotvec).as_matrix(), fraction * delta[:3, 3]
    )


def _quat_xyzw(pose: FloatArray) -> FloatArray:
    from scipy.spatial.transform import Rotation

    out: FloatArray = Rotation.from_matrix(pose[:3, :3]).as_quat()
    return out


def run(
    source: LioSource, config: LioConfig = LioConfig(), decisions: Decisions | None = None
) -> LioSlam:
    """The LIO system over every sweep of ``source``; its wall time is in the sweep records."""
    slam = LioSlam(source.imu if config.use_imu else None, config, decisions)
    for i in range(len(source.stamps)):
        slam.step(source.scan(i))
    return slam
