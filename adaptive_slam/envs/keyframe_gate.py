"""The keyframe / loop-closure gate of the multitask LiDAR–inertial paper, on the 2D ICP SLAM.

At every scan the agent takes the paper's two Bernoulli actions (Sec. III-D): ``keyframe``
(a_{k+1} = 1: keep the scan as a map keyframe, 0: skip it) and ``loop`` (a^lc_{k+1} = 1: run a
loop-closure search at this scan if it becomes a keyframe, 0: don't). The scan is registered first
(:meth:`Slam2D.track`), so the observation describes the candidate frame whose fate is decided;
the decision is then applied (:meth:`Slam2D.commit`) and the next scan is registered.

The observation follows the paper's unified interface x_{k+1} = [z^imu_[t_k,t], Δp_{k+1},
Δθ_{k+1}, q_{k+1}, o^sys_k, ō^sys(t)] (Sec. III-B), as the two token types of its shared temporal
encoder (Sec. III-C). A 2D laser log has no IMU, so the per-scan motion tokens since the last
keyframe play the role of the IMU samples between t_k and t: ``imu`` (T_max, 6) holds, per scan
since the last keyframe (newest last, left-padded, at most T_max), the ICP increment from the
previous scan [dx, dy, dθ] (m, rad, in the previous pose's frame), its inlier ratio, its residual
(m) and the time since the previous scan (s); ``imu_mask`` (T_max,) is True on valid rows.
``context`` (the context token; fields in :data:`CONTEXT_FIELDS`) holds the candidate frame's
features ‖Δp‖, |Δθ| since the last keyframe and the match quality q (inlier ratio), the 2D
constrainability score [θ, x, y] where the pipeline reports one (zeros otherwise), and the loop
retrieval cues (count of, and distance to the nearest of, the older keyframes a search would
consider), followed by bookkeeping the policy cannot see otherwise (scans since the last keyframe
/ T_max, keyframes since the last loop search, the built-in rule's decision H_{k+1}, and whether
this keyframe is forced). Features are raw; the paper's fixed standardisation is the trainer's.

Rewards (Sec. III-D; the paper's displayed equations are unnumbered, cited by name):
r^kf = a(α1‖Δp‖ + α2‖Δθ‖ + α3 q) − α4 a and r^lc = a^lc V − β a^lc, with V = 1 when the geometric
verification accepts a closure; ``reward`` is their sum, and the two parts are also returned as
``reward_keyframe`` / ``reward_loop`` so that a trainer can fit the paper's separate value
functions V^kf and V^lc. Ground truth never enters either: it is used only for the position error
in :attr:`KeyframeGateEnv.last_info`.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Binary, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from adaptive_slam.envs.sources import ScanSource
from adaptive_slam.errors import ConfigError
from adaptive_slam.geometry import se2
from adaptive_slam.slam2d.config import Slam2DConfig
from adaptive_slam.slam2d.slam import Slam2D, TrackedScan

FloatArray = NDArray[np.float64]

#: Per-scan motion token (the 2D stand-in for one IMU sample of z^imu_[t_k,t]).
TOKEN_FIELDS: tuple[str, ...] = (
    "dx_m",
    "dy_m",
    "dtheta_rad",
    "inlier_ratio",
    "residual_m",
    "dt_s",
)

#: The context token: the candidate frame's [Δp, Δθ, q], o^sys (constrainability) and the loop cues.
CONTEXT_FIELDS: tuple[str, ...] = (
    "motion_m",  # ‖Δp_{k+1}‖ since the last keyframe
    "motion_rad",  # |Δθ_{k+1}| since the last keyframe
    "quality",  # q_{k+1}: inlier ratio of the candidate's registration
    "constrainability_theta",
    "constrainability_x",
    "constrainability_y",
    "n_loop_candidates",  # older keyframes within the loop search radius
    "nearest_candidate_m",  # distance to the nearest of them (the search radius when none)
    "steps_since_keyframe",  # scans since the last keyframe / T_max (not capped)
    "keyframes_since_loop_search",
    "heuristic_keyframe",  # H_{k+1}: the built-in distance/angle rule's decision
    "forced_keyframe",  # the safety rule keeps this scan whatever the action
)


@dataclass(frozen=True)
class KeyframeRewardConfig:
    """Weights of the paper's keyframe and loop-closure rewards (Sec. III-D).

    r^kf = a(α1‖Δp‖ + α2‖Δθ‖ + α3 q) − α4 a with ‖Δp‖ in metres, ‖Δθ‖ in radians (both since the
    last keyframe) and q the candidate's inlier ratio in [0, 1]: ``alpha1`` per metre, ``alpha2``
    per radian, ``alpha3``, ``alpha4`` (the redundancy cost of a keyframe). r^lc = a^lc V − β a^lc
    with a^lc = 1 when a verification actually ran (the scan became a keyframe, the loop action
    was 1 and a candidate was in range) and V = 1 when a closure was accepted: ``closure_reward``
    (1 in the paper's equation) and ``beta``. The paper gives none of these values; the defaults
    put the break-even of a keep at about the built-in rule's thresholds (0.3 m, 0.26 rad) for a
    typical q ≈ 0.95: α1 = 2 /m, α2 = 2.4 /rad, α3 = 0.4, α4 = 1, and β = 0.2 so that a trigger
    pays off when more than one in five verifications succeeds. Not in the paper (off by default):
    ``over_budget_penalty``, subtracted at every keep while the episode holds more than 1 +
    ``keyframes_per_m`` · (metres travelled, estimated) keyframes, and ``r_max``, the symmetric
    clip the paper applies to each reward during training (its standardisation is left to the
    trainer).
    """

    alpha1: float = 2.0
    alpha2: float = 2.4
    alpha3: float = 0.4
    alpha4: float = 1.0
    closure_reward: float = 1.0
    beta: float = 0.2
    keyframes_per_m: float | None = None
    over_budget_penalty: float = 0.0
    r_max: float | None = None

    def keyframe_reward(self, keep: bool, motion_m: float, motion_rad: float, q: float) -> float:
        """r^kf for the applied decision ``keep`` (a), motion since the last keyframe and q."""
        a = float(keep)
        r = a * (self.alpha1 * motion_m + self.alpha2 * motion_rad + self.alpha3 * q)
        return self._clip(r - self.alpha4 * a)

    def loop_reward(self, triggered: bool, verified: bool) -> float:
        """r^lc for a verification that ran (a^lc) and whether it closed a loop (V)."""
        a = float(triggered)
        return self._clip(a * self.closure_reward * float(verified) - self.beta * a)

    def _clip(self, r: float) -> float:
        return r if self.r_max is None else float(np.clip(r, -self.r_max, self.r_max))


def gate_specs() -> tuple[Composite, Unbounded, Composite]:
    """The action, reward and done specs of a keyframe / loop gate (this env and the LIO's
    ``envs.lio_gate.LioGateEnv``): float 0/1 ``keyframe`` and ``loop`` actions (``Binary(1)``),
    one reward, ``done`` / ``terminated`` / ``truncated``."""
    f32 = torch.float32
    flag = Categorical(n=2, shape=(1,), dtype=torch.bool)
    return (
        Composite(keyframe=Binary(n=1, dtype=f32), loop=Binary(n=1, dtype=f32)),
        Unbounded(shape=(1,), dtype=f32),
        Composite(done=flag.clone(), terminated=flag.clone(), truncated=flag.clone()),
    )


class KeyframeGateEnv(EnvBase):
    """PPO's environment for the paper's keyframe and loop-trigger heads on :class:`Slam2D`.

    One episode is one pass over ``source`` (a :class:`ScanSource`), truncated after ``max_steps``
    decisions when given. The first usable scan is always a keyframe; every later usable scan is
    one step (scans with too few valid beams are skipped silently). Actions ``keyframe`` and
    ``loop`` are float 0/1 of shape (1,) (``Binary(1)`` specs of dtype float32, what a
    ``torch.distributions.Bernoulli`` head samples, e.g. inside tensordict's
    ``CompositeDistribution``); values above 0.5 mean 1. Safety rule: a scan whose motion since the
    last keyframe reaches ``max_keyframe_gap_m`` or ``max_keyframe_gap_rad`` (default 3× the
    built-in rule's distance and angle thresholds) is kept whatever the action, so the map never
    starves; with ``two_stage`` a scan the built-in rule accepts is kept too (the paper's rule
    K = K^H ∪ {k+1 | H = 0 ∩ RL}); both are recorded in :attr:`last_info` (``forced_reason``).
    Observation sizes are fixed at construction: ``imu`` (t_max, 6), ``imu_mask`` (t_max,),
    ``context`` (12,). :attr:`last_info` describes the last step, including ``position_error_m``
    against the source's ground truth (NaN without one).
    """

    def __init__(
        self,
        source: ScanSource,
        *,
        slam_config: Slam2DConfig | None = None,
        reward: KeyframeRewardConfig | None = None,
        t_max: int = 16,
        max_steps: int | None = None,
        max_keyframe_gap_m: float | None = None,
        max_keyframe_gap_rad: float | None = None,
        two_stage: bool = False,
        device: torch.device | str = "cpu",
    ) -> None:
        if t_max < 1:
            raise ConfigError(f"t_max must be >= 1, got {t_max}")
        if max_steps is not None and max_steps < 1:
            raise ConfigError(f"max_steps must be >= 1, got {max_steps}")
        super().__init__(device=device, batch_size=torch.Size([]))
        self.source = source
        self.slam_config = slam_config or Slam2DConfig()
        self.reward_config = reward or KeyframeRewardConfig()
        self.t_max = int(t_max)
        self.max_steps = max_steps
        tracking = self.slam_config.tracking
        self.max_keyframe_gap_m = (
            3.0 * tracking.keyframe_distance_m if max_keyframe_gap_m is None else max_keyframe_gap_m
        )
        self.max_keyframe_gap_rad = (
            3.0 * tracking.keyframe_angle_rad
            if max_keyframe_gap_rad is None
            else max_keyframe_gap_rad
        )
        self.two_stage = two_stage
        self.slam = Slam2D(self.slam_config)
        self.last_info: dict[str, Any] = {}
        self._seed: int | None = None
        self._pending: TrackedScan | None = None
        self._pending_info: dict[str, Any] = {}
        self._candidates: tuple[NDArray[np.int64], FloatArray] = (
            np.zeros(0, dtype=np.int64),
            np.zeros(0),
        )
        self._tokens: deque[FloatArray] = deque(maxlen=self.t_max)
        self._steps_since_keyframe = 0
        self._keyframes_since_search = 0
        self._travel_m = 0.0
        self._n_steps = 0
        self._prev_pose = np.zeros(3)
        self._prev_time = 0.0
        self._origin_gt: FloatArray | None = None
        self._make_specs()

    # --- specs ---------------------------------------------------------------------------------
    def _make_specs(self) -> None:
        f32 = torch.float32
        self.observation_spec = Composite(
            imu=Unbounded(shape=(self.t_max, len(TOKEN_FIELDS)), dtype=f32),
            imu_mask=Categorical(n=2, shape=(self.t_max,), dtype=torch.bool),
            context=Unbounded(shape=(len(CONTEXT_FIELDS),), dtype=f32),
            reward_keyframe=Unbounded(shape=(1,), dtype=f32),
            reward_loop=Unbounded(shape=(1,), dtype=f32),
        )
        self.action_spec, self.reward_spec, self.done_spec = gate_specs()

    # --- EnvBase -------------------------------------------------------------------------------
    def _set_seed(self, seed: int | None) -> None:
        # the seed picks the next episode; later resets let the source move on by itself
        self._seed = seed

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs: Any) -> TensorDictBase:
        self.slam = Slam2D(self.slam_config)
        self.source.reset(self._seed)
        self._seed = None
        self._tokens.clear()
        self._steps_since_keyframe = 0
        self._keyframes_since_search = 0
        self._travel_m = 0.0
        self._n_steps = 0
        self._origin_gt = None
        self.last_info = {}
        while (item := self.source.next()) is not None:
            scan, info = item
            result = self.slam.commit(self.slam.track(scan))
            if not result.skipped:
                self._prev_pose, self._prev_time = result.pose.copy(), float(scan.timestamp)
                gt = info.get("gt_pose")
                self._origin_gt = None if gt is None else np.asarray(gt, dtype=float)
                break
        else:
            raise ConfigError(f"scan source {self.source!r} yields no scan with enough points")
        self._advance()
        if self._pending is None:
            raise ConfigError(f"scan source {self.source!r} yields fewer than two usable scans")
        return self._output(0.0, 0.0, terminated=False, truncated=False, with_reward=False)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        pending = self._pending
        if pending is None:
            raise ConfigError("step() after the end of the episode; call reset()")
        want_keyframe = bool(tensordict.get("keyframe").reshape(-1)[0] > 0.5)
        want_loop = bool(tensordict.get("loop").reshape(-1)[0] > 0.5)
        forced = self._forced_reason(pending)
        keep = want_keyframe or bool(forced)
        n_candidates = len(self._candidates[0])
        attempts = self.slam.counters["n_loop_attempts"]
        result = self.slam.commit(pending, keyframe=keep, loop=want_loop)
        triggered = self.slam.counters["n_loop_attempts"] > attempts
        closed = bool(result.stats.get("loop_closed", False))
        motion_m = float(np.hypot(pending.motion[0], pending.motion[1]))
        motion_rad = abs(float(pending.motion[2]))
        q = float(pending.match["inlier_ratio"])
        cfg = self.reward_config
        r_kf = cfg.keyframe_reward(keep, motion_m, motion_rad, q)
        over_budget = keep and self._over_budget()
        if over_budget:
            r_kf -= cfg.over_budget_penalty
        r_lc = cfg.loop_reward(triggered, closed)
        self.last_info = {
            "scan_index": int(pending.scan.index),
            "keyframe_action": want_keyframe,
            "loop_action": want_loop,
            "keyframe": keep,
            "forced": bool(forced),
            "forced_reason": forced,
            "heuristic_keyframe": pending.keyframe_rule,
            "loop_triggered": triggered,
            "loop_closed": closed,
            "n_loop_candidates": n_candidates,
            "motion_m": motion_m,
            "motion_rad": motion_rad,
            "quality": q,
            "over_budget": over_budget,
            "reward_keyframe": r_kf,
            "reward_loop": r_lc,
            "reward": r_kf + r_lc,
            "n_keyframes": len(self.slam.keyframes),
            "n_loop_attempts": self.slam.counters["n_loop_attempts"],
            "n_loop_closures": self.slam.counters["n_loop_closures"],
            "n_skipped_scans": self.slam.counters["n_skipped_scans"],
            "time_ms": float(result.stats.get("time_ms", np.nan)),
            "position_error_m": self._position_error(result.pose),
        }
        if keep:
            self._tokens.clear()
            self._steps_since_keyframe = 0
            self._keyframes_since_search = 0 if triggered else self._keyframes_since_search + 1
        self._prev_pose, self._prev_time = result.pose.copy(), float(pending.scan.timestamp)
        self._n_steps += 1
        self._advance()
        truncated = self.max_steps is not None and self._n_steps >= self.max_steps
        return self._output(
            r_kf, r_lc, terminated=self._pending is None, truncated=truncated, with_reward=True
        )

    # --- internals -----------------------------------------------------------------------------
    def _advance(self) -> None:
        """Register the next usable scan of the source as the pending candidate (None at the end),
        appending its motion token."""
        self._pending, self._pending_info = None, {}
        while (item := self.source.next()) is not None:
            scan, info = item
            tracked = self.slam.track(scan)
            if tracked.skipped:
                self.slam.commit(tracked)
                continue
            inc = se2.between(self._prev_pose, tracked.pose)
            self._travel_m += float(np.hypot(inc[0], inc[1]))
            residual = float(tracked.match.get("final_error_m", np.nan))
            token = [
                inc[0],
                inc[1],
                inc[2],
                float(tracked.match["inlier_ratio"]),
                residual if np.isfinite(residual) else 0.0,
                float(scan.timestamp) - self._prev_time,
            ]
            self._tokens.append(np.asarray(token, dtype=float))
            self._steps_since_keyframe += 1
            self._pending, self._pending_info = tracked, info
            self._candidates = self.slam.loop_candidates(tracked.pose)
            return

    def _forced_reason(self, pending: TrackedScan) -> str:
        if (
            np.hypot(pending.motion[0], pending.motion[1]) >= self.max_keyframe_gap_m
            or abs(pending.motion[2]) >= self.max_keyframe_gap_rad
        ):
            return "max_motion"
        if self.two_stage and pending.keyframe_rule:
            return "heuristic"
        return ""

    def _over_budget(self) -> bool:
        budget = self.reward_config.keyframes_per_m
        # counted after the commit, so the keyframe just added is included
        return budget is not None and len(self.slam.keyframes) > 1 + budget * self._travel_m

    def _position_error(self, pose: FloatArray) -> float:
        gt = self._pending_info.get("gt_pose")
        if gt is None or self._origin_gt is None:
            return float("nan")
        # SLAM poses live in the frame of the first scan; place them in the ground truth's frame
        world = se2.compose(self._origin_gt, pose)
        err = world[:2] - np.asarray(gt, dtype=float)[:2]
        return float(np.hypot(err[0], err[1]))

    def _context(self) -> FloatArray:
        ctx = np.zeros(len(CONTEXT_FIELDS))
        ctx[8] = self._steps_since_keyframe / self.t_max
        ctx[9] = self._keyframes_since_search
        pending = self._pending
        if pending is None:
            return ctx
        ctx[0] = np.hypot(pending.motion[0], pending.motion[1])
        ctx[1] = abs(pending.motion[2])
        ctx[2] = pending.match["inlier_ratio"]
        score = pending.match.get("constrainability", pending.stats.get("constrainability"))
        if score is not None and np.size(score) == 3:
            ctx[3:6] = np.asarray(score, dtype=float).reshape(3)
        ids, dist = self._candidates
        ctx[6] = len(ids)
        ctx[7] = dist[0] if len(dist) else self.slam_config.loop_closure.search_radius_m
        ctx[10] = float(pending.keyframe_rule)
        ctx[11] = float(bool(self._forced_reason(pending)))
        return ctx

    def _output(
        self, r_kf: float, r_lc: float, *, terminated: bool, truncated: bool, with_reward: bool
    ) -> TensorDictBase:
        imu = np.zeros((self.t_max, len(TOKEN_FIELDS)), dtype=np.float32)
        mask = np.zeros(self.t_max, dtype=bool)
        n = len(self._tokens)
        if n:
            imu[self.t_max - n :] = np.stack(self._tokens)
            mask[self.t_max - n :] = True
        f32 = torch.float32
        out: dict[str, torch.Tensor] = {
            "imu": torch.as_tensor(imu),
            "imu_mask": torch.as_tensor(mask),
            "context": torch.as_tensor(self._context(), dtype=f32),
            "reward_keyframe": torch.tensor([r_kf], dtype=f32),
            "reward_loop": torch.tensor([r_lc], dtype=f32),
            "done": torch.tensor([terminated or truncated]),
            "terminated": torch.tensor([terminated]),
            "truncated": torch.tensor([truncated]),
        }
        if with_reward:
            out["reward"] = torch.tensor([r_kf + r_lc], dtype=f32)
        return TensorDict(out, batch_size=torch.Size([]), device=self.device)
