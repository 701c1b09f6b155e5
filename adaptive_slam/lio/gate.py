"""The multitask paper's controller inside the LIO back-end, without the networks: its decision
points, observation, standardisation, deployment rules and bias injection (numpy only).

:class:`GateSession` drives :meth:`LioSlam.process <adaptive_slam.lio.slam.LioSlam.process>` for
one sequence and turns each decision the back-end waits for into a :class:`DecisionPoint` for
a policy — the training env (``envs.lio_gate.LioGateEnv``) or the deployed controller
(``apps.lio_controller.LearnedGate``) — and applies the policy's :class:`GateAction` by the paper's
rules (Sec. III-A, III-D of the shared-encoder multitask paper):

* **keyframe** (one point per registered sweep): the heuristic pre-filter H (LIO-SAM's rules,
  :class:`~adaptive_slam.lio.decisions.HeuristicDecisions`) decides first; only a sweep H rejects
  is re-screened by the policy, ``K = K^H ∪ {k | H = 0 ∧ p_kf > 0.85}``. A point H accepts, or
  taken while the back-end is over its compute budget (the graphs' last optimisation above
  ``budget_ms``), is *forced*: H's answer is applied, the point says ``live=False`` (the env
  masks the heads there, so it is never trained on as the policy's decision) — it still feeds
  the encoder and the IMU head, which run at every sweep.
* **loop** (after a new keyframe): the two streams of the paper, direct (LIO-SAM's radius
  candidate) and retrieval (the Scan Context match, shown when its distance is within
  ``retrieval_gate``), one point each when eligible (old enough, the attempt interval
  respected). Deployed (``mode="threshold"``): an attempt when ``max(u_dir, u_ret) ≥ τ``, on the
  stream with the larger confidence; geometric verification stays the final authority.
  Training (``mode="sample"``): the streams are offered in turn and the first sampled trigger is
  verified (the other stream is then not offered).
* **IMU bias** (at every keyframe point, the one with the sweep's IMU window): the head's
  estimate b̂ is smoothed ``b̃ = α b̃⁻ + (1 − α) b̂``, held when it jumps by more than
  ``bias_jump`` from b̃⁻ (an anomaly), clipped to ``bias_clip`` in magnitude and injected as a
  ``PriorFactorConstantBias`` on the following IMU states (``LioSlam.bias_prior``); b̃ is
  written back into the next observation, as the paper's buffer.

Observation (Sec. III-B): the IMU tokens z_[t_k, t] (the raw samples since the last sweep's
decision, :data:`TOKEN_FIELDS`, newest last, at most ``t_max``, masked where absent) and the
context token :data:`CONTEXT_FIELDS` — the decision's kind, the candidate frame's [Δp, Δθ, q],
o_sys (keyframes, graph size, optimisation time, residual, loop attempts) and its running mean,
the loop cues, the smoothed bias and the back-end's own bias estimate, with presence flags for
the groups that can be missing (their entries are zero after standardisation). Every entry is
standardised with fixed statistics from the training sequences (:class:`ObservationStats`,
:func:`collect_statistics`) and clipped symmetrically to ``±clip``.

Ground truth never enters this module (the env adds the bias target for the IMU head's loss).
"""

from __future__ import annotations

import json
from collections.abc import Callable, Generator, Iterable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from adaptive_slam.datasets.pointcloud import PointCloudScan
from adaptive_slam.errors import ConfigError, InputFormatError
from adaptive_slam.geometry import se3
from adaptive_slam.lio.decisions import (
    DecisionRequest,
    HeuristicDecisions,
    KeyframeCandidate,
    LoopCandidate,
    LoopChoice,
)
from adaptive_slam.lio.graph import BiasPrior

FloatArray = NDArray[np.float64]

#: One IMU token: a raw sample of z^imu (specific force m/s², turn rate rad/s, both in the
#: LiDAR frame) and its time before the decision [s].
TOKEN_FIELDS: tuple[str, ...] = ("acc_x", "acc_y", "acc_z", "gyro_x", "gyro_y", "gyro_z", "age_s")

#: The context token.
CONTEXT_FIELDS: tuple[str, ...] = (
    # the decision's kind
    "kind_keyframe",
    "kind_loop_direct",
    "kind_loop_retrieval",
    # the candidate frame: Δp (m) and Δθ (rotation vector, rad) from the last keyframe, in its
    # frame, their norms, and the registration quality q
    "dp_x",
    "dp_y",
    "dp_z",
    "dtheta_x",
    "dtheta_y",
    "dtheta_z",
    "dp_m",
    "dtheta_rad",
    "inlier_ratio",
    "fitness_m2",
    "converged",
    "iterations",
    "speed_mps",
    "time_since_keyframe_s",
    # the sweep against the IMU over it (ours; the paper's "stability cues from sequential
    # odometry"): the mean measured turn rate less the LiDAR odometry's over the sweep, and the
    # mean specific force less the one the odometry's acceleration and gravity imply (both in
    # the sensor frame) — what a bias leaves behind
    "sweep_cues_present",
    "gyro_residual_x",
    "gyro_residual_y",
    "gyro_residual_z",
    "acc_residual_x",
    "acc_residual_y",
    "acc_residual_z",
    "heuristic",  # H's answer: keep (keyframe point) / would attempt this stream (loop point)
    # o_sys
    "n_keyframes",
    "n_factors",
    "optimisation_ms",
    "residual_m2",
    "loop_attempts",
    # ō_sys: the running mean of o_sys over the sequence
    "mean_n_keyframes",
    "mean_n_factors",
    "mean_optimisation_ms",
    "mean_residual_m2",
    "mean_loop_attempts",
    # loop cues (loop points only)
    "loop_cues_present",
    "candidate_distance_m",
    "candidate_time_gap_s",
    "sc_distance",
    "sc_yaw_abs_rad",
    "time_since_attempt_s",
    "loop_success_ratio",
    # the smoothed bias b̃⁻ written back, and the back-end's own estimate
    "smoothed_bias_present",
    "smoothed_acc_x",
    "smoothed_acc_y",
    "smoothed_acc_z",
    "smoothed_gyro_x",
    "smoothed_gyro_y",
    "smoothed_gyro_z",
    "backend_bias_present",
    "backend_acc_x",
    "backend_acc_y",
    "backend_acc_z",
    "backend_gyro_x",
    "backend_gyro_y",
    "backend_gyro_z",
)
_C = {name: i for i, name in enumerate(CONTEXT_FIELDS)}
#: Flags, kinds and presence entries are not standardised (they stay 0 / 1).
_RAW = tuple(
    i
    for i, name in enumerate(CONTEXT_FIELDS)
    if name.startswith("kind_") or name.endswith("_present") or name in ("heuristic", "converged")
)
_LOOP_CUES = tuple(range(_C["candidate_distance_m"], _C["loop_success_ratio"] + 1))
_SMOOTHED = tuple(range(_C["smoothed_acc_x"], _C["smoothed_gyro_z"] + 1))
_BACKEND = tuple(range(_C["backend_acc_x"], _C["backend_gyro_z"] + 1))
_SWEEP = tuple(range(_C["gyro_residual_x"], _C["acc_residual_z"] + 1))
#: the groups that can be absent: (presence flag, entries)
_GROUPS = (
    ("loop_cues_present", _LOOP_CUES),
    ("smoothed_bias_present", _SMOOTHED),
    ("backend_bias_present", _BACKEND),
    ("sweep_cues_present", _SWEEP),
)

PointKind = Literal["keyframe", "loop_direct", "loop_retrieval"]
GateMode = Literal["sample", "threshold", "calibrate", "heuristic"]


@dataclass(frozen=True)
class GateConfig:
    """Settings of the controller's deployment rules (metres, radians, seconds, m/s², rad/s).

    ``keyframe_head`` / ``loop_head`` / ``bias_head``: which heads act (the paper's Table II
    rows: none is the heuristic back-end, ``bias_head`` alone "+ IMU", with ``keyframe_head``
    "+ IMU + KF", all three "full"). ``prefilter``: the heuristic H of the controlled back-end
    when the keyframe head acts — LIO-SAM's rules with ``prefilter_translation_m`` /
    ``prefilter_rotation_rad`` (2 m, 0.4 rad: twice LIO-SAM's 1 m / 0.2 rad, so that the policy
    re-screens the sweeps in between; without the keyframe head H is LIO-SAM's own rule, since
    ``K = K^H ∪ …`` can only add keyframes). ``keyframe_threshold`` 0.85 (the paper's, fixed);
    ``loop_threshold`` τ (calibrated on the tuning sequence with
    :func:`calibrate_loop_threshold`, then frozen); ``retrieval_gate`` the Scan Context distance
    up to which the retrieval stream offers its match. ``budget_ms``: above this last graph
    optimisation time the heuristic decides (masked). ``smoothing`` α, ``bias_jump`` the
    anomaly hold (acc, gyro per axis), ``bias_clip`` the magnitude clip, ``bias_prior_sigmas``
    the injected prior's sigmas (the IMU's turn-on bias spreads), ``inject_bias``,
    ``bias_prior_at`` where (``LioSlam.bias_prior_at``: "window", the first node of each IMU
    graph window — one prior per segment the back-end re-anchors —, or "node", every sweep's
    node: measured to pin the bias to the head's lagging estimate, BENCHMARKS §13). ``t_max`` IMU
    tokens (a 0.1 s sweep at 100 Hz holds 10). ``clip``: the observations' symmetric clip (in
    standard deviations)."""

    keyframe_head: bool = True
    loop_head: bool = True
    bias_head: bool = True
    prefilter_translation_m: float = 2.0
    prefilter_rotation_rad: float = 0.4
    keyframe_threshold: float = 0.85
    loop_threshold: float = 0.5
    retrieval_gate: float = 0.4
    budget_ms: float = 200.0
    smoothing: float = 0.9
    bias_jump: tuple[float, float] = (0.05, 2.5e-3)
    bias_clip: tuple[float, float] = (0.1, 5e-3)
    bias_prior_sigmas: tuple[float, float] = (0.02, 1e-3)
    inject_bias: bool = True
    bias_prior_at: str = "window"
    t_max: int = 16
    clip: float = 5.0

    def __post_init__(self) -> None:
        for key in ("prefilter_translation_m", "prefilter_rotation_rad", "budget_ms", "clip"):
            value = getattr(self, key)
            if not (np.isfinite(value) and value > 0):
                raise ConfigError(f"gate.{key}={value!r}: must be a positive number")
        for key in ("keyframe_threshold", "loop_threshold", "smoothing"):
            value = getattr(self, key)
            if not 0.0 <= value <= 1.0:
                raise ConfigError(f"gate.{key}={value!r}: must be in [0, 1]")
        for key in ("bias_jump", "bias_clip", "bias_prior_sigmas"):
            value = getattr(self, key)
            if len(value) != 2 or not all(np.isfinite(v) and v > 0 for v in value):
                raise ConfigError(f"gate.{key}={value!r}: must be two positive numbers")
        if int(self.t_max) < 1:
            raise ConfigError(f"gate.t_max={self.t_max!r}: must be >= 1")
        if self.bias_prior_at not in ("window", "node"):
            raise ConfigError(f"gate.bias_prior_at={self.bias_prior_at!r}: use window or node")

    def heuristic(self) -> HeuristicDecisions:
        """H of the controlled back-end (see the class docstring)."""
        if not self.keyframe_head:
            return HeuristicDecisions()
        return HeuristicDecisions(
            min_translation_m=self.prefilter_translation_m,
            min_rotation_rad=self.prefilter_rotation_rad,
        )


@dataclass
class ObservationStats:
    """Fixed standardisation statistics (from the training sequences): per-entry mean and
    standard deviation of the IMU tokens and of the context, the biases' standard deviation
    (the IMU head works in these units), and the mean / standard deviation of the two rewards
    (``reward_keyframe``, ``reward_loop``: (mean, std))."""

    token_mean: FloatArray
    token_std: FloatArray
    context_mean: FloatArray
    context_std: FloatArray
    bias_std: FloatArray
    reward_keyframe: tuple[float, float] = (0.0, 1.0)
    reward_loop: tuple[float, float] = (0.0, 1.0)
    sources: list[str] = field(default_factory=list)

    def tokens(self, raw: FloatArray, clip: float) -> FloatArray:
        """Standardised, clipped tokens (n, 7)."""
        return np.clip((raw - self.token_mean) / self.token_std, -clip, clip)

    def context(self, raw: FloatArray, clip: float) -> FloatArray:
        """The standardised, clipped context; flags stay raw, absent groups zero."""
        out = np.clip((raw - self.context_mean) / self.context_std, -clip, clip)
        out[list(_RAW)] = raw[list(_RAW)]
        for flag, group in _GROUPS:
            if raw[_C[flag]] < 0.5:
                out[list(group)] = 0.0
        return out

    def to_json(self) -> dict[str, Any]:
        """A JSON-ready dict (field names, lists)."""
        out = {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in asdict(self).items()}
        out["token_fields"] = list(TOKEN_FIELDS)
        out["context_fields"] = list(CONTEXT_FIELDS)
        return out

    def save(self, path: Path) -> None:
        """Write :meth:`to_json` to ``path`` (atomically: a temporary file renamed)."""
        tmp = path.with_suffix(path.suffix + ".tmp")
        tmp.write_text(json.dumps(self.to_json(), indent=1))
        tmp.replace(path)

    @classmethod
    def load(cls, path: Path) -> ObservationStats:
        """Read a file written by :meth:`save`; a file that is not one raises
        :class:`InputFormatError` naming it."""
        try:
            data = json.loads(Path(path).read_text())
        except (OSError, ValueError) as exc:
            raise InputFormatError(path, None, f"not observation statistics ({exc})") from None
        return cls.from_json(data, path)

    @classmethod
    def from_json(cls, data: Any, origin: str | Path = "statistics") -> ObservationStats:
        """The statistics of a :meth:`to_json` dict; anything else raises
        :class:`InputFormatError` naming ``origin``."""
        try:
            if data["token_fields"] != list(TOKEN_FIELDS) or data["context_fields"] != list(
                CONTEXT_FIELDS
            ):
                raise KeyError("the fields differ from this version's")
            return cls(
                token_mean=np.asarray(data["token_mean"], float),
                token_std=np.asarray(data["token_std"], float),
                context_mean=np.asarray(data["context_mean"], float),
                context_std=np.asarray(data["context_std"], float),
                bias_std=np.asarray(data["bias_std"], float),
                reward_keyframe=(
                    float(data["reward_keyframe"][0]),
                    float(data["reward_keyframe"][1]),
                ),
                reward_loop=(float(data["reward_loop"][0]), float(data["reward_loop"][1])),
                sources=list(data.get("sources", [])),
            )
        except (ValueError, KeyError, TypeError) as exc:
            raise InputFormatError(origin, None, f"not observation statistics ({exc})") from None

    @classmethod
    def identity(cls, bias_std: FloatArray | None = None) -> ObservationStats:
        """Zero means, unit deviations (what :func:`collect_statistics` starts from)."""
        return cls(
            np.zeros(len(TOKEN_FIELDS)),
            np.ones(len(TOKEN_FIELDS)),
            np.zeros(len(CONTEXT_FIELDS)),
            np.ones(len(CONTEXT_FIELDS)),
            np.array([0.02] * 3 + [1e-3] * 3) if bias_std is None else bias_std,
        )


@dataclass(frozen=True)
class DecisionPoint:
    """One decision the policy is asked for (or, ``live=False``, shown while H decides).

    ``imu`` (t_max, 7) and ``imu_mask`` (t_max,) the standardised tokens, ``context`` the
    standardised context token, ``raw_context`` before standardisation; ``heuristic`` H's
    answer; ``reason`` why a point is not live ("heuristic": H accepted, "budget",
    "no_head"); ``motion_m`` / ``motion_rad`` / ``quality`` the keyframe reward's inputs;
    ``stamp`` of the sweep."""

    kind: PointKind
    live: bool
    heuristic: bool
    reason: str
    imu: NDArray[np.float32]
    imu_mask: NDArray[np.bool_]
    context: NDArray[np.float32]
    raw_context: FloatArray
    motion_m: float
    motion_rad: float
    quality: float
    stamp: float


@dataclass(frozen=True)
class GateAction:
    """The policy's answer to a point: ``keep`` / ``trigger`` (sampled, for ``mode="sample"``),
    ``p_keyframe`` / ``u_loop`` (its confidences, for ``mode="threshold"``) and ``bias`` (6,:
    the IMU head's estimate in :attr:`ObservationStats.bias_std` units; ``None``: none)."""

    keep: bool = False
    trigger: bool = False
    p_keyframe: float = 0.0
    u_loop: float = 0.0
    bias: FloatArray | None = None


#: What a point's driver returns: the action for it.
Policy = Callable[[DecisionPoint], GateAction]


class GateSession:
    """The controller's side of one LIO run (see the module docstring). ``sweep(scan)`` is a
    generator of :class:`DecisionPoint` that is sent a :class:`GateAction` for each and returns
    the sweep's pose; :meth:`step` drives it with a ``policy`` callable. ``mode``: "sample"
    (training), "threshold" (deployment: 0.85 and τ), "calibrate" (as "threshold", but every
    loop candidate's best stream is verified whatever its confidence, and each (max u,
    accepted) pair goes to :attr:`calibration` — :func:`calibrate_loop_threshold` turns them into
    τ), "heuristic" (H alone: every point is shown, none is live — for the statistics)."""

    def __init__(
        self,
        slam: Any,
        config: GateConfig = GateConfig(),
        stats: ObservationStats | None = None,
        mode: GateMode = "threshold",
    ) -> None:
        self.slam = slam
        self.cfg = config
        self.stats = stats or ObservationStats.identity()
        self.mode = mode
        self.heuristic = config.heuristic()
        slam.hooks = self.heuristic  # the loop search's time gap is H's
        slam.bias_prior_at = config.bias_prior_at
        self.smoothed: FloatArray | None = None
        self.bias_anomalies = 0
        self.bias_updates = 0
        self.bias_history: list[tuple[float, FloatArray]] = []  # (stamp, b̃) after each update
        self._imu_end = -np.inf  # the last IMU sample time already given to the encoder
        self._poses: list[tuple[float, FloatArray]] = []  # the last three sweeps', for the cues
        self._osys_now = np.zeros(5)  # o_sys of the last keyframe point
        self._pending_attempts: int | None = None  # loops before a triggered verification
        self._osys_sum = np.zeros(5)
        self._osys_n = 0
        self._last_frame: dict[str, Any] = {}
        self.calibration: list[tuple[float, bool]] = []
        self._calibrating: float | None = None
        self.counts = {"keyframe_points": 0, "keyframe_live": 0, "loop_points": 0, "forced": 0}

    # ----------------------------------------------------------------------------- driving
    def step(self, scan: PointCloudScan, policy: Policy) -> FloatArray:
        """One sweep with ``policy`` answering every point; the sweep's pose."""
        gen = self.sweep(scan)
        try:
            point = next(gen)
            while True:
                point = gen.send(policy(point))
        except StopIteration as done:
            pose: FloatArray = done.value
            return pose

    def sweep(self, scan: PointCloudScan) -> Generator[DecisionPoint, GateAction, FloatArray]:
        """The generator of one sweep's points (see the class docstring)."""
        inner = self.slam.process(scan)
        try:
            request = next(inner)
            while True:
                if isinstance(request.candidate, KeyframeCandidate):
                    answer: bool | LoopChoice = yield from self._keyframe(scan, request)
                else:
                    answer = yield from self._loop(request)
                request = inner.send(answer)
        except StopIteration as done:
            pose: FloatArray = done.value
            if self._calibrating is not None:  # the verification ran by now
                outcome = self.loop_outcome()
                if outcome is not None:
                    self.calibration.append((self._calibrating, outcome["accepted"]))
                self._calibrating = None
            return pose

    # ---------------------------------------------------------------------------- keyframes
    def _keyframe(
        self, scan: PointCloudScan, request: DecisionRequest
    ) -> Generator[DecisionPoint, GateAction, bool]:
        c = request.candidate
        assert isinstance(c, KeyframeCandidate)
        h = self.heuristic.keyframe(c)
        reason = ""
        if h:
            reason = "heuristic"
        elif c.last_optimisation_ms > self.cfg.budget_ms:
            reason = "budget"
        elif not self.cfg.keyframe_head or self.mode == "heuristic":
            reason = "no_head"
        live = not reason
        slam = self.slam
        delta = se3.between(slam.kf_poses[-1], slam.pose)
        self._last_frame = {
            "dp": delta[:3, 3],
            "dtheta": _rotvec(delta),
            "quality": c.inlier_ratio,
            "fitness": c.fitness_m2 if np.isfinite(c.fitness_m2) else 1.0,
            "converged": float(c.converged),
            "iterations": float(c.iterations),
            "speed": c.speed_mps,
            "since": c.time_since_keyframe_s,
        }
        self._last_frame["sweep"] = self._sweep_cues(c.stamp)
        self._osys(c.n_keyframes, c.n_factors, c.last_optimisation_ms, c.loop_attempts)
        span = float(np.max(scan.times)) if scan.times is not None and len(scan) else 0.1
        tokens = self._imu_tokens(scan.stamp + span)
        raw = self._context("keyframe", h)
        point = self._point("keyframe", live, h, reason, tokens, raw, c)
        self.counts["keyframe_points"] += 1
        self.counts["keyframe_live"] += int(live)
        self.counts["forced"] += int(not live)
        action = yield point
        if self.cfg.bias_head and action.bias is not None:
            self.update_bias(np.asarray(action.bias, float), scan.stamp)
        if live and self.mode in ("threshold", "calibrate"):
            keep = action.p_keyframe > self.cfg.keyframe_threshold
        elif live:
            keep = bool(action.keep)
        else:
            keep = h
        slam.log.record(
            request,
            keep,
            gate_live=int(live),
            gate_reason=reason,
            gate_heuristic=int(h),
            p_keyframe=action.p_keyframe if live else float("nan"),
        )
        return keep

    # -------------------------------------------------------------------------------- loops
    def _streams(self, c: LoopCandidate) -> list[tuple[PointKind, LoopChoice, bool]]:
        """The eligible streams (kind, choice, H would attempt it) of a loop candidate."""
        h = self.heuristic
        if c.time_since_attempt_s < h.min_interval_s:
            return []
        out: list[tuple[PointKind, LoopChoice, bool]] = []
        h_choice = h.attempt_loop(c)
        if (
            c.radius_index >= 0
            and c.radius_distance_m <= h.radius_m
            and c.radius_time_gap_s >= h.min_time_gap_s
        ):
            out.append(("loop_direct", "radius", h_choice == "radius"))
        if (
            c.sc_index >= 0
            and c.sc_distance <= max(self.cfg.retrieval_gate, h.sc_threshold)
            and c.sc_time_gap_s >= h.min_time_gap_s
        ):
            out.append(("loop_retrieval", "scan_context", h_choice == "scan_context"))
        return out

    def _loop(self, request: DecisionRequest) -> Generator[DecisionPoint, GateAction, LoopChoice]:
        c = request.candidate
        assert isinstance(c, LoopCandidate)
        streams = self._streams(c)
        h_choice = self.heuristic.attempt_loop(c)
        over = self.slam.graph.last_update_ms > self.cfg.budget_ms
        if not streams or not self.cfg.loop_head or self.mode == "heuristic" or over:
            reason = "budget" if over else "no_head"
            for kind, _, h in streams if self.mode == "heuristic" else []:
                yield self._point(kind, False, h, reason, None, self._context(kind, h, c), None)
            self.slam.log.record(request, h_choice, gate_live=0, gate_reason=reason)
            return self._after_loop(h_choice)
        best: tuple[float, LoopChoice] = (-1.0, "none")
        confidences: dict[str, float] = {}
        for kind, choice, h in streams:
            point = self._point(kind, True, h, "", None, self._context(kind, h, c), None)
            self.counts["loop_points"] += 1
            action = yield point
            confidences[kind] = action.u_loop
            if self.mode == "sample":
                if action.trigger:
                    best = (1.0, choice)
                    break
            elif action.u_loop > best[0]:
                best = (action.u_loop, choice)
        choice = best[1]
        if self.mode == "threshold" and best[0] < self.cfg.loop_threshold:
            choice = "none"
        if self.mode == "calibrate":
            self._calibrating = best[0]
        self.slam.log.record(
            request,
            choice,
            gate_live=1,
            gate_reason="",
            u_direct=confidences.get("loop_direct", float("nan")),
            u_retrieval=confidences.get("loop_retrieval", float("nan")),
        )
        return self._after_loop(choice)

    def _after_loop(self, choice: LoopChoice) -> LoopChoice:
        # the verification runs after the answer is sent; its record is read back then
        self._pending_attempts = len(self.slam.loops) if choice != "none" else None
        return choice

    def loop_outcome(self) -> dict[str, Any] | None:
        """The outcome of the last triggered attempt once the back-end ran it (``accepted``,
        ``fitness_m2``), ``None`` when none ran."""
        n = self._pending_attempts
        if n is None or len(self.slam.loops) <= n:
            return None
        lp = self.slam.loops[n]
        return {"accepted": bool(lp.accepted), "fitness_m2": float(lp.fitness_m2)}

    # ------------------------------------------------------------------------ the IMU head
    def update_bias(self, estimate_std: FloatArray, stamp: float) -> None:
        """Smooth, hold, clip and inject an IMU-head estimate (in ``bias_std`` units)."""
        b_hat = estimate_std * self.stats.bias_std
        jump = np.array([self.cfg.bias_jump[0]] * 3 + [self.cfg.bias_jump[1]] * 3)
        clip = np.array([self.cfg.bias_clip[0]] * 3 + [self.cfg.bias_clip[1]] * 3)
        if self.smoothed is None:
            smoothed = b_hat
        elif np.any(np.abs(b_hat - self.smoothed) > jump) or not np.all(np.isfinite(b_hat)):
            self.bias_anomalies += 1
            return  # held
        else:
            a = self.cfg.smoothing
            smoothed = a * self.smoothed + (1.0 - a) * b_hat
        self.smoothed = np.clip(smoothed, -clip, clip)
        self.bias_updates += 1
        self.bias_history.append((stamp, self.smoothed.copy()))
        if self.cfg.inject_bias:
            self.slam.bias_prior = BiasPrior(
                self.smoothed[:3], self.smoothed[3:], self.cfg.bias_prior_sigmas
            )

    # ------------------------------------------------------------------------- observation
    def _sweep_cues(self, stamp: float) -> FloatArray | None:
        """[gyro residual (3), acc residual (3)] of the sweep at ``stamp`` (see
        :data:`CONTEXT_FIELDS`), ``None`` until three sweeps are known or without an IMU."""
        slam, imu = self.slam, self.slam.imu
        self._poses.append((stamp, np.array(slam.pose)))
        self._poses = self._poses[-3:]
        if imu is None or len(self._poses) < 3:
            return None
        (t0, p0), (t1, p1), (t2, p2) = self._poses
        dt1, dt2 = t1 - t0, t2 - t1
        sel = (imu.times > t1) & (imu.times <= t2)
        if dt1 <= 0 or dt2 <= 0 or not sel.any():
            return None
        gyro = imu.gyro[sel].mean(0) - _rotvec(se3.between(p1, p2)) / dt2
        accel = ((p2[:3, 3] - p1[:3, 3]) / dt2 - (p1[:3, 3] - p0[:3, 3]) / dt1) / (
            0.5 * (dt1 + dt2)
        )
        gravity = np.array([0.0, 0.0, -9.81])
        mid = p1[:3, :3]  # the attitude over the sweep (t1 .. t2)
        acc = imu.acc[sel].mean(0) - mid.T @ (accel - gravity)
        return np.concatenate([gyro, acc])

    def _osys(self, n_kf: int, n_factors: int, opt_ms: float, attempts: int) -> None:
        fitness = self._last_frame.get("fitness", 0.0)
        self._osys_now = np.array([n_kf, n_factors, opt_ms, fitness, attempts], float)
        self._osys_sum += self._osys_now
        self._osys_n += 1

    def _imu_tokens(self, until: float) -> FloatArray:
        """Raw tokens (n, 7) of the samples in (last window end, ``until``], newest last."""
        imu = self.slam.imu
        if imu is None:
            return np.zeros((0, len(TOKEN_FIELDS)))
        lo = np.searchsorted(imu.times, self._imu_end, side="right")
        hi = np.searchsorted(imu.times, until, side="right")
        lo = max(lo, hi - self.cfg.t_max)
        self._imu_end = max(self._imu_end, until)
        t = imu.times[lo:hi]
        return np.column_stack([imu.acc[lo:hi], imu.gyro[lo:hi], until - t])

    def _context(self, kind: PointKind, h: bool, loop: LoopCandidate | None = None) -> FloatArray:
        ctx = np.zeros(len(CONTEXT_FIELDS))
        ctx[_C["kind_" + kind]] = 1.0
        f = self._last_frame
        if f:
            ctx[_C["dp_x"] : _C["dp_z"] + 1] = f["dp"]
            ctx[_C["dtheta_x"] : _C["dtheta_z"] + 1] = f["dtheta"]
            ctx[_C["dp_m"]] = float(np.linalg.norm(f["dp"]))
            ctx[_C["dtheta_rad"]] = float(np.linalg.norm(f["dtheta"]))
            ctx[_C["inlier_ratio"]] = f["quality"]
            ctx[_C["fitness_m2"]] = f["fitness"]
            ctx[_C["converged"]] = f["converged"]
            ctx[_C["iterations"]] = f["iterations"]
            ctx[_C["speed_mps"]] = f["speed"]
            ctx[_C["time_since_keyframe_s"]] = f["since"]
            if f.get("sweep") is not None:
                ctx[_C["sweep_cues_present"]] = 1.0
                ctx[_SWEEP[0] : _SWEEP[-1] + 1] = f["sweep"]
        ctx[_C["heuristic"]] = float(h)
        ctx[_C["n_keyframes"] : _C["loop_attempts"] + 1] = self._osys_now
        if self._osys_n:
            mean = self._osys_sum / self._osys_n
            ctx[_C["mean_n_keyframes"] : _C["mean_loop_attempts"] + 1] = mean
        if loop is not None:
            direct = kind == "loop_direct"
            ctx[_C["loop_cues_present"]] = 1.0
            ctx[_C["candidate_distance_m"]] = (
                loop.radius_distance_m if direct else loop.sc_distance_m
            )
            ctx[_C["candidate_time_gap_s"]] = (
                loop.radius_time_gap_s if direct else loop.sc_time_gap_s
            )
            ctx[_C["sc_distance"]] = loop.sc_distance if loop.sc_index >= 0 else 1.0
            ctx[_C["sc_yaw_abs_rad"]] = abs(loop.sc_yaw_rad) if loop.sc_index >= 0 else 0.0
            ctx[_C["time_since_attempt_s"]] = min(loop.time_since_attempt_s, 1e3)
            ctx[_C["loop_success_ratio"]] = loop.loops_accepted / max(loop.loop_attempts, 1)
            ctx[_LOOP_CUES[0] : _LOOP_CUES[-1] + 1] = np.nan_to_num(
                ctx[_LOOP_CUES[0] : _LOOP_CUES[-1] + 1], posinf=1e3, neginf=-1e3
            )
        if self.smoothed is not None:
            ctx[_C["smoothed_bias_present"]] = 1.0
            ctx[_SMOOTHED[0] : _SMOOTHED[-1] + 1] = self.smoothed / self.stats.bias_std
        backend = self.slam.bias_estimate()
        if backend is not None:
            ctx[_C["backend_bias_present"]] = 1.0
            ctx[_BACKEND[0] : _BACKEND[-1] + 1] = backend / self.stats.bias_std
        return ctx

    def _point(
        self,
        kind: PointKind,
        live: bool,
        h: bool,
        reason: str,
        tokens: FloatArray | None,
        raw: FloatArray,
        c: KeyframeCandidate | None,
    ) -> DecisionPoint:
        t_max, clip = self.cfg.t_max, self.cfg.clip
        imu = np.zeros((t_max, len(TOKEN_FIELDS)), np.float32)
        mask = np.zeros(t_max, bool)
        if tokens is not None and len(tokens):
            n = len(tokens)
            imu[t_max - n :] = self.stats.tokens(tokens, clip)
            mask[t_max - n :] = True
        f = self._last_frame
        return DecisionPoint(
            kind=kind,
            live=live,
            heuristic=h,
            reason=reason,
            imu=imu,
            imu_mask=mask,
            context=self.stats.context(raw, clip).astype(np.float32),
            raw_context=raw,
            motion_m=float(np.linalg.norm(f.get("dp", np.zeros(3)))),
            motion_rad=float(np.linalg.norm(f.get("dtheta", np.zeros(3)))),
            quality=float(f.get("quality", 0.0)),
            stamp=float(c.stamp) if c is not None else float("nan"),
        )


def _rotvec(pose: FloatArray) -> FloatArray:
    from scipy.spatial.transform import Rotation

    out: FloatArray = Rotation.from_matrix(pose[:3, :3]).as_rotvec()
    return out


# ----------------------------------------------------------------------------- statistics
def collect_statistics(
    sessions: Iterable[tuple[str, GateSession, Iterable[PointCloudScan]]],
    keyframe_reward: Callable[[bool, float, float, float], float],
    loop_reward: Callable[[bool, bool], float],
    bias_truth: Callable[[str, float], FloatArray | None] | None = None,
) -> ObservationStats:
    """Statistics from heuristic runs: each ``(name, session, scans)`` (a session in
    ``mode="heuristic"``) is run over its scans with H deciding; every point's raw tokens and
    context are pooled; the rewards' statistics are those of a uniformly random policy on the
    points H leaves open (a = 0 / 1 with equal chance: the keyframe reward with the points'
    motion and quality; the loop reward with the verification success rate of H's own
    attempts, 0.5 when it made none); ``bias_truth(name, stamp)`` gives the true biases, whose
    standard deviation scales the IMU head (the IMU's turn-on spreads when unknown)."""
    tokens: list[FloatArray] = []
    contexts: list[FloatArray] = []
    gains: list[float] = []
    biases: list[FloatArray] = []
    names: list[str] = []
    attempts = accepted = 0
    for name, session, scans in sessions:
        names.append(name)
        for scan in scans:
            gen = session.sweep(scan)
            try:
                point = next(gen)
                while True:
                    contexts.append(point.raw_context)
                    if point.kind == "keyframe":
                        # raw: the statistics' session standardises with the identity and
                        # does not clip (statistics_config)
                        tokens.extend(point.imu[point.imu_mask].astype(float))
                        if not point.heuristic:
                            gains.append(
                                keyframe_reward(
                                    True, point.motion_m, point.motion_rad, point.quality
                                )
                            )
                        if bias_truth is not None:
                            truth = bias_truth(name, point.stamp)
                            if truth is not None:
                                biases.append(truth)
                    point = gen.send(GateAction())
            except StopIteration:
                pass
        attempts += len(session.slam.loops)
        accepted += sum(lp.accepted for lp in session.slam.loops)
    if not contexts:
        raise ConfigError("observation statistics: the training sequences gave no decision point")
    tok = np.array(tokens) if tokens else np.zeros((1, len(TOKEN_FIELDS)))
    ctx = np.array(contexts)
    stats = ObservationStats(
        token_mean=tok.mean(0),
        token_std=_spread(tok),
        context_mean=ctx.mean(0),
        context_std=_spread(ctx),
        bias_std=(
            np.maximum(np.array(biases).std(0), np.array([0.01] * 3 + [5e-4] * 3))
            if len(biases) > 1
            else np.array([0.02] * 3 + [1e-3] * 3)
        ),
        sources=names,
    )
    # a group that can be absent is standardised over the points where it is present (else the
    # zeros of the absent points would squeeze it)
    for flag, group in _GROUPS:
        present = ctx[:, _C[flag]] > 0.5
        cols = list(group)
        if present.sum() > 1:
            stats.context_mean[cols] = ctx[present][:, cols].mean(0)
            stats.context_std[cols] = _spread(ctx[present][:, cols])
        else:
            stats.context_mean[cols], stats.context_std[cols] = 0.0, 1.0
    for i in _RAW:
        stats.context_mean[i], stats.context_std[i] = 0.0, 1.0
    stats.reward_keyframe = _half_stats(np.array(gains), keyframe_reward(False, 0, 0, 0))
    rate = accepted / attempts if attempts else 0.5
    on = np.array([loop_reward(True, True)] * 1 + [loop_reward(True, False)] * 1)
    weights = np.array([rate, 1 - rate])
    mean_on = float(on @ weights)
    sq_on = float((on**2) @ weights)
    stats.reward_loop = _mix(mean_on, sq_on, loop_reward(False, False))
    return stats


def _spread(values: FloatArray) -> FloatArray:
    """Per-column standard deviation; 1 where a column never varied in the training data (an
    entry the heuristic runs never filled, e.g. the smoothed bias: it is then shown as is)."""
    std = values.std(0)
    return np.where(std > 1e-9, std, 1.0)


def _half_stats(on: FloatArray, off: float) -> tuple[float, float]:
    if len(on) == 0:
        return (0.0, 1.0)
    return _mix(float(on.mean()), float((on**2).mean()), off)


def _mix(mean_on: float, sq_on: float, off: float) -> tuple[float, float]:
    mean = 0.5 * (mean_on + off)
    var = 0.5 * (sq_on + off**2) - mean**2
    return (mean, float(np.sqrt(max(var, 1e-12))))


def statistics_config(config: GateConfig) -> GateConfig:
    """The gate settings a statistics run uses: the same H, no clipping of the raw values."""
    return replace(config, clip=1e12)


# --------------------------------------------------------------------------- calibration
def calibrate_loop_threshold(confidences: FloatArray, verified: FloatArray) -> float:
    """τ from a tuning run that verified every offered loop point: its confidences ``u`` and
    whether each verification passed ``V``; the threshold (one of the ``u``) that maximises
    F1 of "u ≥ τ" against V (ties: the higher τ). With no point, or none verified, 0.5."""
    u = np.asarray(confidences, float)
    v = np.asarray(verified, bool)
    if len(u) == 0 or not v.any():
        return 0.5
    best, tau = -1.0, 0.5
    for t in np.unique(u):
        pred = u >= t
        tp = float(np.sum(pred & v))
        f1 = 2 * tp / (pred.sum() + v.sum())
        if f1 >= best:
            best, tau = f1, float(t)
    return tau
