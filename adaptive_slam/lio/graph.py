"""The keyframe factor graph of the LIO back-end: GTSAM iSAM2 over Pose3 X(k), velocity V(k) and
IMU bias B(k).

Factors: priors on the first keyframe's pose, velocity and bias; optionally a zero-mean bias prior
on every ``bias_bound_every``-th later keyframe (the IMU's turn-on bias spread: a bound on the
bias's magnitude, whatever its random walk allows); a ``CombinedImuFactor`` (the
``PreintegratedCombinedMeasurements`` between two keyframes, bias random walk included) and a
LiDAR-odometry ``BetweenFactorPose3`` between consecutive keyframes; loop-closure
``BetweenFactorPose3`` between any two. iSAM2 relinearises as LIO-SAM's (relinearizeThreshold
0.1, relinearizeSkip 1), and after a loop factor runs extra update iterations as LIO-SAM does.
It factorises with QR where LIO-SAM keeps GTSAM's default Cholesky: with the IMU factors in the
same graph (LIO-SAM keeps them in a separate one) and the tight odometry factors, Cholesky
declared the system indeterminate at velocity 137 of simulated drive 04; QR does not.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import gtsam
import numpy as np
from gtsam.symbol_shorthand import B, V, X
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class KeyframeState:
    """Optimised state of one keyframe: pose (4, 4) world-from-LiDAR, velocity (3,) m/s in the
    world, accelerometer bias (3,) m/s² and gyroscope bias (3,) rad/s."""

    pose: FloatArray
    velocity: FloatArray
    acc_bias: FloatArray
    gyro_bias: FloatArray

    def nav_state(self) -> gtsam.NavState:
        """The pose and velocity as a GTSAM ``NavState``."""
        p = gtsam.Pose3(self.pose)
        return gtsam.NavState(p.rotation(), p.translation(), self.velocity)

    def bias(self) -> gtsam.imuBias.ConstantBias:
        """The biases as a GTSAM ``ConstantBias``."""
        return gtsam.imuBias.ConstantBias(self.acc_bias, self.gyro_bias)


@dataclass(frozen=True)
class BiasPrior:
    """A bias estimate injected into a graph as a prior factor on a bias state (the multitask
    controller's IMU head): ``acc`` / ``gyro`` (3,) biases, ``sigmas`` (m/s², rad/s) of the
    prior (per axis, the same on the three)."""

    acc: FloatArray
    gyro: FloatArray
    sigmas: tuple[float, float]

    def factor(self, key: int) -> gtsam.PriorFactorConstantBias:
        """The ``PriorFactorConstantBias`` on ``key``."""
        noise = gtsam.noiseModel.Diagonal.Sigmas(
            np.array([self.sigmas[0]] * 3 + [self.sigmas[1]] * 3)
        )
        bias = gtsam.imuBias.ConstantBias(np.asarray(self.acc, float), np.asarray(self.gyro, float))
        return gtsam.PriorFactorConstantBias(key, bias, noise)


def pose_sigmas(rotation_rad: float, translation_m: float) -> gtsam.noiseModel.Diagonal:
    """A diagonal Pose3 noise model (GTSAM's order: rotation first)."""
    return gtsam.noiseModel.Diagonal.Sigmas(
        np.array([rotation_rad] * 3 + [translation_m] * 3, dtype=float)
    )


class KeyframeGraph:
    """iSAM2 over the keyframes (see the module docstring). ``use_imu=False`` keeps only the pose
    variables and the LiDAR factors (the LiDAR-only odometry of the same front-end).
    ``prior_pose_sigmas``: (roll and pitch rad, yaw rad, translation m) of the first pose's
    prior; the velocity and bias priors are isotropic per block. ``bias_bound_sigmas`` (m/s²,
    rad/s; ``None``: none): the zero-mean bias prior on every ``bias_bound_every``-th keyframe
    after the first."""

    def __init__(
        self,
        use_imu: bool = True,
        relinearize_threshold: float = 0.1,
        relinearize_skip: int = 1,
        prior_pose_sigmas: tuple[float, float, float] = (0.05, 1e-3, 1e-3),
        prior_velocity_sigma: float = 1.0,
        prior_acc_bias_sigma: float = 0.05,
        prior_gyro_bias_sigma: float = 5e-3,
        factorization: str = "QR",
        bias_bound_sigmas: tuple[float, float] | None = None,
        bias_bound_every: int = 1,
    ) -> None:
        params = gtsam.ISAM2Params()
        params.setRelinearizeThreshold(relinearize_threshold)
        params.relinearizeSkip = relinearize_skip
        params.setFactorization(factorization)
        self.isam = gtsam.ISAM2(params)
        self.use_imu = use_imu
        # roll and pitch are observable against gravity, so only loosely held (the first
        # attitude is the accelerometer's, off by the car's acceleration); yaw and position are
        # the gauge and held tightly. Pose3 tangent order: rotation (body x, y, z), translation.
        tilt, yaw, trans = prior_pose_sigmas
        self.prior_pose = gtsam.noiseModel.Diagonal.Sigmas(
            np.array([tilt if use_imu else yaw, tilt if use_imu else yaw, yaw] + [trans] * 3)
        )
        self.prior_velocity = gtsam.noiseModel.Isotropic.Sigma(3, prior_velocity_sigma)
        self.prior_bias = gtsam.noiseModel.Diagonal.Sigmas(
            np.array([prior_acc_bias_sigma] * 3 + [prior_gyro_bias_sigma] * 3)
        )
        self.bias_bound = (
            None
            if bias_bound_sigmas is None
            else gtsam.noiseModel.Diagonal.Sigmas(
                np.array([bias_bound_sigmas[0]] * 3 + [bias_bound_sigmas[1]] * 3)
            )
        )
        self.bias_bound_every = max(int(bias_bound_every), 1)
        self.n_keyframes = 0
        self.n_factors = 0
        self.n_loop_factors = 0
        self.last_update_ms = 0.0
        self.estimate = gtsam.Values()

    def add_first(
        self,
        state: KeyframeState,
        velocity_noise: gtsam.noiseModel.Base | None = None,
        bias_noise: gtsam.noiseModel.Base | None = None,
        bias_prior: BiasPrior | None = None,
    ) -> None:
        """Keyframe 0 with priors on its pose, velocity and bias (the velocity and bias priors'
        noise: ``velocity_noise`` / ``bias_noise`` when given, e.g. the marginals of a previous
        window's last keyframe; the constructor's otherwise), and ``bias_prior`` (a learned
        estimate) as a second prior on its bias."""
        graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
        pose = gtsam.Pose3(state.pose)
        graph.add(gtsam.PriorFactorPose3(X(0), pose, self.prior_pose))
        values.insert(X(0), pose)
        if self.use_imu:
            v_noise = self.prior_velocity if velocity_noise is None else velocity_noise
            b_noise = self.prior_bias if bias_noise is None else bias_noise
            graph.add(gtsam.PriorFactorVector(V(0), state.velocity, v_noise))
            graph.add(gtsam.PriorFactorConstantBias(B(0), state.bias(), b_noise))
            if bias_prior is not None:
                graph.add(bias_prior.factor(B(0)))
            values.insert(V(0), np.asarray(state.velocity, float))
            values.insert(B(0), state.bias())
        self._update(graph, values, 1)
        self.n_keyframes = 1

    def add_keyframe(
        self,
        guess: KeyframeState,
        odometry: FloatArray,
        odometry_noise: gtsam.noiseModel.Base,
        pim: gtsam.PreintegratedCombinedMeasurements | None,
        bias_prior: BiasPrior | None = None,
    ) -> int:
        """Keyframe k = ``n_keyframes`` with initial value ``guess``, the LiDAR-odometry relative
        pose ``odometry`` (4, 4) from keyframe k − 1 and, with the IMU, the preintegrated
        measurement ``pim`` between them and ``bias_prior`` on its bias; returns k."""
        k = self.n_keyframes
        graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
        graph.add(gtsam.BetweenFactorPose3(X(k - 1), X(k), gtsam.Pose3(odometry), odometry_noise))
        values.insert(X(k), gtsam.Pose3(guess.pose))
        if self.use_imu:
            if pim is None:
                raise ValueError("add_keyframe with the IMU needs a preintegrated measurement")
            graph.add(gtsam.CombinedImuFactor(X(k - 1), V(k - 1), X(k), V(k), B(k - 1), B(k), pim))
            values.insert(V(k), np.asarray(guess.velocity, float))
            values.insert(B(k), guess.bias())
            if self.bias_bound is not None and k % self.bias_bound_every == 0:
                zero = gtsam.imuBias.ConstantBias(np.zeros(3), np.zeros(3))
                graph.add(gtsam.PriorFactorConstantBias(B(k), zero, self.bias_bound))
            if bias_prior is not None:
                graph.add(bias_prior.factor(B(k)))
        self.n_keyframes = k + 1
        self._update(graph, values, 1)
        return k

    def add_anchored(
        self,
        guess: KeyframeState,
        pose_noise: gtsam.noiseModel.Base,
        pim: gtsam.PreintegratedCombinedMeasurements,
        bias_prior: BiasPrior | None = None,
    ) -> int:
        """Keyframe k = ``n_keyframes`` of an IMU graph anchored on the LiDAR poses (LIO-SAM's
        ``imuPreintegration``): a prior at ``guess.pose`` (the LiDAR odometry's pose, noise
        ``pose_noise``: LIO-SAM's correction noise) and the preintegrated IMU ``pim`` from
        keyframe k − 1, no between factor, and ``bias_prior`` (a learned bias estimate) as a
        ``PriorFactorConstantBias`` on its bias; returns k."""
        if not self.use_imu:
            raise ValueError("add_anchored needs an IMU graph (use_imu=True)")
        k = self.n_keyframes
        graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
        pose = gtsam.Pose3(guess.pose)
        graph.add(gtsam.PriorFactorPose3(X(k), pose, pose_noise))
        graph.add(gtsam.CombinedImuFactor(X(k - 1), V(k - 1), X(k), V(k), B(k - 1), B(k), pim))
        values.insert(X(k), pose)
        values.insert(V(k), np.asarray(guess.velocity, float))
        values.insert(B(k), guess.bias())
        if bias_prior is not None:
            graph.add(bias_prior.factor(B(k)))
        self.n_keyframes = k + 1
        self._update(graph, values, 1)
        return k

    def marginal_noise(self, k: int) -> tuple[gtsam.noiseModel.Base, gtsam.noiseModel.Base]:
        """Gaussian noise models of keyframe ``k``'s velocity and bias marginals (what LIO-SAM
        carries into a new IMU graph when it resets one)."""
        v = self.isam.marginalCovariance(V(k))
        b = self.isam.marginalCovariance(B(k))
        return gtsam.noiseModel.Gaussian.Covariance(v), gtsam.noiseModel.Gaussian.Covariance(b)

    def add_loop(self, i: int, j: int, relative: FloatArray, variance: float) -> None:
        """A loop-closure factor: keyframe j seen from keyframe i is ``relative`` (4, 4), with an
        isotropic variance (LIO-SAM: the ICP fitness score) on all six components; five extra
        iSAM2 iterations follow, as LIO-SAM."""
        graph = gtsam.NonlinearFactorGraph()
        noise = gtsam.noiseModel.Diagonal.Variances(np.full(6, max(variance, 1e-6)))
        graph.add(gtsam.BetweenFactorPose3(X(i), X(j), gtsam.Pose3(relative), noise))
        self.n_loop_factors += 1
        self._update(graph, gtsam.Values(), 6)

    def _update(self, graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, n: int) -> None:
        start = time.perf_counter()
        self.isam.update(graph, values)
        for _ in range(n - 1):
            self.isam.update()
        self.estimate = self.isam.calculateEstimate()
        self.n_factors += graph.size()
        self.last_update_ms = 1e3 * (time.perf_counter() - start)

    def state(self, k: int) -> KeyframeState:
        """The current estimate of keyframe ``k`` (velocity and biases zero without the IMU)."""
        pose = self.estimate.atPose3(X(k)).matrix()
        if not self.use_imu:
            return KeyframeState(pose, np.zeros(3), np.zeros(3), np.zeros(3))
        bias = self.estimate.atConstantBias(B(k))
        return KeyframeState(
            pose,
            np.asarray(self.estimate.atVector(V(k)), float),
            np.asarray(bias.accelerometer(), float),
            np.asarray(bias.gyroscope(), float),
        )

    def poses(self) -> FloatArray:
        """All keyframe poses (K, 4, 4), current estimate."""
        return np.array([self.estimate.atPose3(X(k)).matrix() for k in range(self.n_keyframes)])
