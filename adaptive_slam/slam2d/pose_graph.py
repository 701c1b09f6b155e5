"""2D pose graph on GTSAM: keyframe poses (``Pose2``), odometry and loop-closure constraints
(``BetweenFactorPose2``), solved incrementally with iSAM2.

Loop-closure factors carry a Cauchy robust kernel, so a wrong closure that passed ICP verification
is down-weighted instead of bending the whole map.
"""

from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np
from numpy.typing import NDArray

from adaptive_slam.config_build import NON_NEGATIVE, POSITIVE, at_least, domains

FloatArray = NDArray[np.float64]


@domains(
    wheel_sigma_xy_m=POSITIVE,
    wheel_sigma_xy_per_m=NON_NEGATIVE,
    wheel_sigma_theta_rad=POSITIVE,
    wheel_sigma_theta_per_rad=NON_NEGATIVE,
    wheel_sigma_theta_per_m=NON_NEGATIVE,
    wheel_slip_sigmas=POSITIVE,
    odom_sigma_xy_m=POSITIVE,
    odom_sigma_theta_rad=POSITIVE,
    loop_sigma_xy_m=POSITIVE,
    loop_sigma_theta_rad=POSITIVE,
    loop_cauchy_k=POSITIVE,
    relinearize_skip=at_least(1),
)
@dataclass(frozen=True)
class PoseGraphConfig:
    """Noise of the constraints (standard deviations in metres and radians) and the loop-closure
    robust-kernel width (in standard deviations).

    With ``wheel_factors`` and a log's wheel odometry, each keyframe also gets an edge from the
    wheel odometry between it and the keyframe before, with a noise model that scales with the
    motion (the usual odometry model): σ_xy = ``wheel_sigma_xy_m`` + ``wheel_sigma_xy_per_m`` ×
    distance, σ_θ = ``wheel_sigma_theta_rad`` + ``wheel_sigma_theta_per_rad`` × |turn| +
    ``wheel_sigma_theta_per_m`` × distance. Scan matching leaves the along-axis motion in a
    corridor to the wheels; without them the chain there is free to stretch, and a closure one
    corridor bay off bends it instead of being pruned. Where the scan-matched motion between
    the two keyframes disagrees with the wheels' by more than ``wheel_slip_sigmas`` (the
    Mahalanobis distance under that model), the wheels slipped: the edge is left out."""

    odom_sigma_xy_m: float = 0.05
    odom_sigma_theta_rad: float = 0.01
    loop_sigma_xy_m: float = 0.05
    loop_sigma_theta_rad: float = 0.01
    loop_cauchy_k: float = 3.0
    relinearize_skip: int = 1
    wheel_factors: bool = False
    wheel_sigma_xy_m: float = 0.01
    wheel_sigma_xy_per_m: float = 0.05
    wheel_sigma_theta_rad: float = 0.005
    wheel_sigma_theta_per_rad: float = 0.1
    wheel_sigma_theta_per_m: float = 0.02
    wheel_slip_sigmas: float = 4.0

    def wheel_sigmas(self, delta: FloatArray) -> FloatArray:
        """Standard deviations [x, y, θ] of a wheel-odometry motion ``delta`` [x, y, θ]."""
        dist = float(np.hypot(delta[0], delta[1]))
        s_xy = self.wheel_sigma_xy_m + self.wheel_sigma_xy_per_m * dist
        s_th = (
            self.wheel_sigma_theta_rad
            + self.wheel_sigma_theta_per_rad * abs(float(delta[2]))
            + self.wheel_sigma_theta_per_m * dist
        )
        return np.array([s_xy, s_xy, s_th])


def _key(i: int) -> int:
    return int(gtsam.symbol("x", i))


class PoseGraph2D:
    """Incremental SE(2) pose graph: add nodes with odometry edges, add loop edges, read poses."""

    def __init__(
        self, config: PoseGraphConfig | None = None, first_prior_sigmas: FloatArray | None = None
    ) -> None:
        self.config = config or PoseGraphConfig()
        # the first node's prior: pinned (the map frame is the first keyframe's) unless given
        self._first_sigmas = (
            np.array([1e-6, 1e-6, 1e-8])
            if first_prior_sigmas is None
            else np.asarray(first_prior_sigmas, dtype=float).reshape(3)
        )
        params = gtsam.ISAM2Params()
        params.relinearizeSkip = self.config.relinearize_skip
        self._isam = gtsam.ISAM2(params)
        self._graph = gtsam.NonlinearFactorGraph()
        self._values = gtsam.Values()
        self._estimate: FloatArray = np.zeros((0, 3))
        c = self.config
        self._odom_noise = gtsam.noiseModel.Diagonal.Sigmas(
            np.array([c.odom_sigma_xy_m, c.odom_sigma_xy_m, c.odom_sigma_theta_rad])
        )
        self._loop_noise = gtsam.noiseModel.Robust.Create(
            gtsam.noiseModel.mEstimator.Cauchy.Create(c.loop_cauchy_k),
            gtsam.noiseModel.Diagonal.Sigmas(
                np.array([c.loop_sigma_xy_m, c.loop_sigma_xy_m, c.loop_sigma_theta_rad])
            ),
        )
        self.n_loops = 0
        self.loops: list[tuple[int, int, FloatArray]] = []
        self._pending_loops: list[int] = []  # positions of loop factors in the pending graph
        self._loop_factor_index: dict[int, int] = {}  # loop number -> iSAM2 factor index
        self.n_pruned = 0
        self._loop_pending = False
        self._n_read = 0
        self._pending_odometry: int | None = None  # position of the newest odometry factor
        self._last_odometry_index: int | None = None  # its iSAM2 factor index

    def __len__(self) -> int:
        return len(self._estimate)

    def add_node(
        self,
        initial: FloatArray,
        odometry: FloatArray | None = None,
        translation_shape: FloatArray | None = None,
    ) -> int:
        """Add the next keyframe at ``initial`` [x, y, θ]; ``odometry`` is its pose in the previous
        keyframe's frame (required except for the first node, which is anchored by a prior).

        ``translation_shape`` (2×2, in the new node's frame, largest eigenvalue 1) shapes the
        translational information of the odometry edge: a direction with eigenvalue e gets the
        standard deviation ``odom_sigma_xy_m / √e``. Scan matching in a straight corridor hardly
        constrains the along-axis motion; an edge that says so lets a later loop closure correct
        that direction instead of fighting an overconfident edge."""
        i = len(self._estimate)
        if i > 0 and odometry is None:
            raise ValueError("odometry is required for every node after the first")
        self._values.insert(_key(i), gtsam.Pose2(*initial))
        if i == 0:
            prior = gtsam.noiseModel.Diagonal.Sigmas(self._first_sigmas)
            self._graph.add(gtsam.PriorFactorPose2(_key(0), gtsam.Pose2(*initial), prior))
        else:
            assert odometry is not None
            self._pending_odometry = self._graph.size()
            self._graph.add(self._odometry_factor(i, odometry, translation_shape))
        self._estimate = np.vstack([self._estimate, np.asarray(initial, dtype=float)[None]])
        return i

    def _odometry_factor(
        self, i: int, odometry: FloatArray, translation_shape: FloatArray | None
    ) -> gtsam.BetweenFactorPose2:
        noise: gtsam.noiseModel.Base = self._odom_noise
        if translation_shape is not None:
            c = self.config
            info = np.zeros((3, 3))
            info[:2, :2] = np.asarray(translation_shape) / c.odom_sigma_xy_m**2
            info[2, 2] = 1.0 / c.odom_sigma_theta_rad**2
            noise = gtsam.noiseModel.Gaussian.Information(info)
        return gtsam.BetweenFactorPose2(_key(i - 1), _key(i), gtsam.Pose2(*odometry), noise)

    def replace_last_odometry(
        self, odometry: FloatArray, translation_shape: FloatArray | None = None
    ) -> FloatArray:
        """Replace the odometry edge of the newest node — a leaf: no loop edge may touch it —
        by ``odometry`` (its pose in the previous node's frame), move the node there and return
        all poses. This is how tracking revises its last keyframe when the next scan shows that
        a rival pose explains both scans better."""
        i = len(self._estimate) - 1
        if i < 1 or self._last_odometry_index is None or self._pending_odometry is not None:
            raise ValueError("the newest node has no optimised odometry edge to replace")
        if any(j == i or k == i for j, k, _ in self.loops):
            raise ValueError(f"node {i} has a loop edge; it is not a leaf of the chain")
        graph = gtsam.NonlinearFactorGraph()
        graph.add(self._odometry_factor(i, odometry, translation_shape))
        update = self._isam.update(graph, gtsam.Values(), [self._last_odometry_index])
        self._last_odometry_index = int(list(update.getNewFactorsIndices())[0])
        for _ in range(3):  # the node moves by up to metres: relinearise until it settles
            self._isam.update()
        p = self._isam.calculateEstimate().atPose2(_key(i))
        self._estimate[i] = (p.x(), p.y(), p.theta())
        return self._estimate

    def add_wheel_odometry(self, delta: FloatArray) -> None:
        """Constrain the newest node's pose in the previous node's frame to the wheel odometry's
        ``delta`` [x, y, θ], with the motion-scaled noise of
        :meth:`PoseGraphConfig.wheel_sigmas`."""
        i = len(self._estimate) - 1
        if i < 1:
            raise ValueError("a wheel-odometry edge needs two nodes")
        noise = gtsam.noiseModel.Diagonal.Sigmas(self.config.wheel_sigmas(delta))
        self._graph.add(gtsam.BetweenFactorPose2(_key(i - 1), _key(i), gtsam.Pose2(*delta), noise))

    def add_prior(self, i: int, pose: FloatArray, information: FloatArray) -> None:
        """Constrain node i to the absolute ``pose`` [x, y, θ] with the 3×3 ``information``
        (in the node's frame, as GTSAM's ``Pose2`` tangent [x, y, θ]) under the loop closures'
        Cauchy kernel: a match against a fixed map (localization on a saved map). Every node is
        read back at the next :meth:`optimize`, as after a loop edge."""
        noise = gtsam.noiseModel.Robust.Create(
            gtsam.noiseModel.mEstimator.Cauchy.Create(self.config.loop_cauchy_k),
            gtsam.noiseModel.Gaussian.Information(np.asarray(information, dtype=float)),
        )
        self._graph.add(gtsam.PriorFactorPose2(_key(i), gtsam.Pose2(*pose), noise))
        self._loop_pending = True

    def add_loop(self, i: int, j: int, relative: FloatArray) -> None:
        """Constrain node j's pose in node i's frame to ``relative`` [x, y, θ]."""
        self._pending_loops.append(self._graph.size())
        self._graph.add(
            gtsam.BetweenFactorPose2(_key(i), _key(j), gtsam.Pose2(*relative), self._loop_noise)
        )
        self.n_loops += 1
        self.loops.append((i, j, np.asarray(relative, dtype=float).copy()))
        self._loop_pending = True

    def optimize(self, extra_iterations: int = 0) -> FloatArray:
        """Feed the pending factors to iSAM2 and return all poses (N, 3).

        Without a new loop edge, earlier nodes of an odometry chain do not move, so only the new
        nodes are read back; after a loop edge every node is."""
        update = self._isam.update(self._graph, self._values)
        indices = list(update.getNewFactorsIndices())
        first_loop = len(self.loops) - len(self._pending_loops)
        for k, position in enumerate(self._pending_loops):
            self._loop_factor_index[first_loop + k] = int(indices[position])
        self._pending_loops = []
        if self._pending_odometry is not None:
            self._last_odometry_index = int(indices[self._pending_odometry])
            self._pending_odometry = None
        for _ in range(extra_iterations):
            self._isam.update()
        self._graph = gtsam.NonlinearFactorGraph()
        self._values = gtsam.Values()
        estimate = self._isam.calculateEstimate()
        n = len(self._estimate)
        first = 0 if self._loop_pending else self._n_read
        for i in range(first, n):
            p = estimate.atPose2(_key(i))
            self._estimate[i] = (p.x(), p.y(), p.theta())
        self._loop_pending, self._n_read = False, n
        return self._estimate

    def prune_last_loop(self, max_error_m: float, max_error_rad: float) -> bool:
        """Remove the most recent loop edge if, after optimisation, the poses still disagree with
        it by more than the bounds (a closure the rest of the graph cannot accommodate is
        wrong); returns whether it was removed."""
        if not self.loops or (len(self.loops) - 1) not in self._loop_factor_index:
            return False
        i, j, measured = self.loops[-1]
        p = self._estimate
        c, s_ = np.cos(p[i, 2]), np.sin(p[i, 2])
        d = p[j, :2] - p[i, :2]
        rel = np.array([c * d[0] + s_ * d[1], -s_ * d[0] + c * d[1], p[j, 2] - p[i, 2]])
        err_t = float(np.hypot(*(rel[:2] - measured[:2])))
        err_r = abs(float((rel[2] - measured[2] + np.pi) % (2 * np.pi) - np.pi))
        if err_t <= max_error_m and err_r <= max_error_rad:
            return False
        index = self._loop_factor_index.pop(len(self.loops) - 1)
        self._isam.update(gtsam.NonlinearFactorGraph(), gtsam.Values(), [index])
        self.loops.pop()
        self.n_loops -= 1
        self.n_pruned += 1
        self._loop_pending = True
        self.optimize(extra_iterations=2)
        return True

    @property
    def poses(self) -> FloatArray:
        """The latest estimate of every node (N, 3)."""
        return self._estimate
