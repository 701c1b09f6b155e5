"""The multitask controller inside the LIO back-end, as PPO's environment and as the deployed
controller (the shared-encoder multitask paper; the rules are in :mod:`adaptive_slam.lio.gate`).

:class:`LioGateEnv` — one step per :class:`~adaptive_slam.lio.gate.DecisionPoint` of the LIO
system over a drive: the keyframe point of every registered sweep, then the loop points of a new
keyframe. Observations: ``imu`` (t_max, 7) and ``imu_mask`` (the IMU tokens), ``context``,
``action_mask`` (2,: whether the keyframe / loop head decides at this point — a forced point,
where H decides, has both False, and the trainer then gives the heads constant logits so that
it is not trained on as the policy's decision), ``bias_target`` (6,: the simulator's true IMU
biases at the sweep in the statistics' units, for the IMU head's supervised loss), and the
per-branch ``reward_keyframe`` / ``reward_loop``. Actions ``keyframe`` / ``loop`` (float 0/1),
and the encoder's ``bias`` estimate when the actor wrote one (the IMU head: smoothed and
injected by the session, as deployed). Rewards as the paper (Sec. III-D): r^kf = a(α1‖Δp‖ +
α2‖Δθ‖ + α3 q) − α4 a, r^lc = a^lc V − β a^lc, standardised with the fixed statistics and
clipped to ±``reward.r_max``; zero on forced points.

:func:`gate_record` / :func:`gate_from_record` — what a checkpoint keeps of the env for
deployment (``apps.lio_controller.LearnedGate`` is the deployed controller).
:func:`make_lio_gate_env` builds the env for Hydra (``conf/env/lio_gate.yaml``).
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from adaptive_slam.config_build import NON_NEGATIVE, at_least, build_dataclass, domains
from adaptive_slam.datasets.pointcloud import PointCloudScan
from adaptive_slam.envs.keyframe_gate import KeyframeRewardConfig, gate_specs
from adaptive_slam.envs.traits import ActionKind, env_traits
from adaptive_slam.errors import ConfigError, InputFormatError
from adaptive_slam.lio.gate import (
    CONTEXT_FIELDS,
    TOKEN_FIELDS,
    DecisionPoint,
    GateAction,
    GateConfig,
    GateSession,
    ObservationStats,
    collect_statistics,
    statistics_config,
)
from adaptive_slam.lio.slam import LioConfig, LioSlam, LioSource

FloatArray = NDArray[np.float64]

__all__ = ["LioGateEnv", "gate_from_record", "gate_record", "load_sources", "make_lio_gate_env"]

#: The loop block a drive list may name as ``synthetic:SEED:SWEEPS`` (``lio.synthetic``): three
#: laps of an 80 × 60 m block, the only training drive with revisits (KITTI 04 and 00's first
#: 600 sweeps hold none).
SYNTHETIC_PREFIX = "synthetic:"

#: The LIO-specific reward weights (``conf/reward/lio_gate.yaml``): a keep breaks even at
#: LIO-SAM's 1 m (α1 = 1 /m) or 0.2 rad (α2 = 5 /rad) for q = 0.9 (α3 = 0.5, α4 = 1.45); a loop
#: trigger pays off when more than one verification in five passes (β = 0.2).
LIO_REWARD = KeyframeRewardConfig(alpha1=1.0, alpha2=5.0, alpha3=0.5, alpha4=1.45, r_max=5.0)


def load_sources(drives: Sequence[str]) -> list[tuple[str, LioSource]]:
    """The drives of a drive list: folders ``read_lio_sequence`` reads, or
    ``synthetic:SEED:SWEEPS``. Each must carry its true IMU biases (simulated drives) — the IMU
    head is trained on them; a drive that does not is refused naming it."""
    from adaptive_slam.datasets.lio_sequence import read_lio_sequence
    from adaptive_slam.lio.synthetic import synthetic_drive
    from adaptive_slam.sim.lidar3d import LidarModel

    out: list[tuple[str, LioSource]] = []
    if not drives:
        raise ConfigError("env.drives: give at least one drive")
    for spec in drives:
        spec = str(spec)
        if spec.startswith(SYNTHETIC_PREFIX):
            parts = spec[len(SYNTHETIC_PREFIX) :].split(":")
            try:
                seed, sweeps = int(parts[0]), int(parts[1]) if len(parts) > 1 else 700
            except ValueError:
                raise ConfigError(
                    f"env.drives: {spec!r}: use synthetic:SEED or synthetic:SEED:SWEEPS"
                ) from None
            lidar = LidarModel(n_rings=32, n_columns=512, max_range_m=80.0)
            seq: Any = synthetic_drive(sweeps, seed=seed, width_m=80, height_m=60, lidar=lidar)
        else:
            path = Path(spec)
            if not path.is_dir():
                raise ConfigError(
                    f"env.drives: {spec}: no such drive folder (make one with adaptive-slam "
                    "simulate-drive --poses ../shared/data/kitti-poses/04.txt --seed 1 "
                    f"--out {spec})"
                )
            seq = read_lio_sequence(path)
            if not getattr(seq, "biases_known", False):
                raise ConfigError(
                    f"env.drives: {spec}: the drive has no true IMU biases (a simulated drive "
                    "has them in imu.csv); the IMU head cannot be trained on it"
                )
        out.append((spec, seq))
    return out


def bias_at(source: LioSource, stamp: float) -> FloatArray:
    """The true IMU biases (6,) at ``stamp`` (the nearest sample)."""
    imu = source.imu
    i = int(np.clip(np.searchsorted(imu.times, stamp), 0, len(imu.times) - 1))
    return np.concatenate([imu.acc_bias[i], imu.gyro_bias[i]])


def compute_statistics(
    sources: Sequence[tuple[str, LioSource]],
    lio: LioConfig,
    gate: GateConfig,
    reward: KeyframeRewardConfig,
    max_sweeps: int | None,
) -> ObservationStats:
    """:func:`~adaptive_slam.lio.gate.collect_statistics` over the first ``max_sweeps`` sweeps
    of each source, H deciding."""
    by_name = dict(sources)

    def runs() -> Iterator[tuple[str, GateSession, Iterator[PointCloudScan]]]:
        for name, src in sources:
            session = GateSession(
                LioSlam(src.imu, lio), statistics_config(gate), None, mode="heuristic"
            )
            n = len(src.stamps) if max_sweeps is None else min(len(src.stamps), max_sweeps)
            yield name, session, (src.scan(i) for i in range(n))

    return collect_statistics(
        runs(),
        reward.keyframe_reward,
        reward.loop_reward,
        lambda name, stamp: bias_at(by_name[name], stamp),
    )


class LioGateEnv(EnvBase):
    """PPO's environment for the multitask heads inside the LIO back-end (module docstring).

    Episode ``e`` runs the LIO over ``sources[(seed + e) % n]`` from a sweep drawn with seed
    ``seed + e`` (``max_sweeps`` sweeps; ``None``: the whole drive from its start), truncated
    after ``max_steps`` decision points when given.
    :attr:`last_info` describes the last step (ground truth kept out of the observation)."""

    def __init__(
        self,
        sources: Sequence[tuple[str, LioSource]],
        stats: ObservationStats,
        *,
        lio: LioConfig | None = None,
        gate: GateConfig | None = None,
        reward: KeyframeRewardConfig = LIO_REWARD,
        max_sweeps: int | None = 700,
        max_steps: int | None = None,
        accuracy_weight: float = 0.0,
        device: torch.device | str = "cpu",
    ) -> None:
        super().__init__(device=device, batch_size=torch.Size([]))
        self.max_steps = max_steps
        self.accuracy_weight = float(accuracy_weight)
        if not sources:
            raise ConfigError("LioGateEnv needs at least one drive")
        self.sources = list(sources)
        self.stats = stats
        self.lio = lio or LioConfig()
        self.gate = gate or GateConfig()
        self.reward_config = reward
        self.max_sweeps = max_sweeps
        self.last_info: dict[str, Any] = {}
        self._seed = 0
        self._episode = 0
        self._gen: Any = None
        self._point: DecisionPoint | None = None
        self.session: GateSession | None = None
        self._first_sweep = 0  # the episode's first sweep (the drift's alignment)
        self._drift_at_point = 0.0  # the drift growth of the current keyframe point
        self._last_stamp = 0.0  # the last point's sweep stamp (loop points have none)
        self._make_specs()

    def _make_specs(self) -> None:
        f32, t = torch.float32, self.gate.t_max
        self.observation_spec = Composite(
            imu=Unbounded(shape=(t, len(TOKEN_FIELDS)), dtype=f32),
            imu_mask=Categorical(n=2, shape=(t,), dtype=torch.bool),
            context=Unbounded(shape=(len(CONTEXT_FIELDS),), dtype=f32),
            action_mask=Categorical(n=2, shape=(2,), dtype=torch.bool),
            bias_target=Unbounded(shape=(6,), dtype=f32),
            reward_keyframe=Unbounded(shape=(1,), dtype=f32),
            reward_loop=Unbounded(shape=(1,), dtype=f32),
        )
        self.action_spec, self.reward_spec, self.done_spec = gate_specs()

    # --- EnvBase -------------------------------------------------------------------------------
    def _set_seed(self, seed: int | None) -> None:
        self._seed = int(seed or 0)
        self._episode = 0

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs: Any) -> TensorDictBase:
        e = self._seed + self._episode
        self._episode += 1
        name, src = self.sources[e % len(self.sources)]
        n = len(src.stamps)
        start = 0
        if self.max_sweeps is not None and n > self.max_sweeps:
            start = int(np.random.default_rng(e).integers(0, n - self.max_sweeps + 1))
        self._source, self._name = src, name
        self._next = start
        self._first_sweep = start
        self._end = n if self.max_sweeps is None else min(n, start + self.max_sweeps)
        self.session = GateSession(LioSlam(src.imu, self.lio), self.gate, self.stats, mode="sample")
        self._gen = None
        self._steps = 0
        self._drift = 0.0
        self._point = self._note_point(self._advance())
        if self._point is None:
            raise ConfigError(f"drive {name}: no decision point in sweeps {start}..{self._end}")
        self.last_info = {"drive": name, "start_sweep": start}
        return self._output(self._point, 0.0, 0.0, done=False, with_reward=False)

    def _advance(self, action: GateAction | None = None) -> DecisionPoint | None:
        """Send ``action`` to the waiting point (if any) and run on to the next point; ``None``
        at the end of the episode's sweeps."""
        if self._gen is not None and action is not None:
            try:
                return self._gen.send(action)
            except StopIteration:
                self._gen = None
        while self._next < self._end:
            assert self.session is not None
            self._gen = self.session.sweep(self._source.scan(self._next))
            self._next += 1
            try:
                return next(self._gen)
            except StopIteration:
                self._gen = None
        return None

    def _position_error(self) -> float:
        """The position error [m] of the sweep being decided against the ground truth, the
        episode's first sweep aligned (NaN without a ground truth; evaluation and training
        only: the observation never holds it)."""
        assert self.session is not None
        truth = getattr(self._source, "groundtruth", None)
        slam = self.session.slam
        if truth is None or slam.pose is None:
            return float("nan")
        from adaptive_slam.geometry import se3

        i = self._next - 1
        align = np.asarray(truth[self._first_sweep]) @ se3.inverse(slam.kf_poses[0])
        return float(np.linalg.norm((align @ slam.pose)[:3, 3] - np.asarray(truth[i])[:3, 3]))

    def _drift_increment(self) -> float:
        """Growth of :meth:`_position_error` since the last keyframe point [m] (0 without a
        ground truth)."""
        err = self._position_error()
        if not np.isfinite(err):
            return 0.0
        grown, self._drift = err - self._drift, err
        return grown

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        point = self._point
        if point is None:
            raise ConfigError("step() after the end of the episode; call reset()")
        keep = bool(tensordict.get("keyframe").reshape(-1)[0] > 0.5)
        trigger = bool(tensordict.get("loop").reshape(-1)[0] > 0.5)
        bias = tensordict.get("bias", None)
        action = GateAction(
            keep=keep,
            trigger=trigger,
            bias=None if bias is None else bias.detach().cpu().reshape(-1).double().numpy(),
        )
        drift = self._drift_at_point  # of this point; _note_point sets the next one's
        nxt = self._note_point(self._advance(action))
        assert self.session is not None
        outcome = self.session.loop_outcome() if point.kind != "keyframe" and trigger else None
        r_kf, r_lc, verified = point_rewards(
            point,
            keep,
            trigger,
            outcome,
            drift,
            self.reward_config,
            self.stats,
            self.accuracy_weight,
        )
        slam = self.session.slam
        self.last_info = {
            "drive": self._name,
            "sweep": self._next - 1,
            "kind": point.kind,
            "live": point.live,
            "reason": point.reason,
            "heuristic": point.heuristic,
            "keyframe_action": keep,
            "loop_action": trigger,
            "loop_verified": verified,
            "reward_keyframe": r_kf,
            "reward_loop": r_lc,
            "n_keyframes": len(slam.kf_poses),
            "n_loop_attempts": len(slam.loops),
            "n_loops_accepted": sum(lp.accepted for lp in slam.loops),
            "position_error_m": self._position_error(),
        }
        self._point = nxt
        self._steps += 1
        if self.max_steps is not None and self._steps >= self.max_steps and nxt is not None:
            self._point = None
            return self._output(nxt, r_kf, r_lc, done=True, with_reward=True, truncated=True)
        if nxt is None:
            truncated = self._end < len(self._source.stamps)
            return self._output(point, r_kf, r_lc, done=True, with_reward=True, truncated=truncated)
        return self._output(nxt, r_kf, r_lc, done=False, with_reward=True)

    def _note_point(self, point: DecisionPoint | None) -> DecisionPoint | None:
        # the drift of a keyframe point's sweep, measured when the point is produced (the pose
        # is the registered one the decision is about)
        if point is not None and point.kind == "keyframe" and self.accuracy_weight > 0:
            self._drift_at_point = self._drift_increment()
        return point

    def _output(
        self,
        point: DecisionPoint,
        r_kf: float,
        r_lc: float,
        *,
        done: bool,
        with_reward: bool,
        truncated: bool = False,
    ) -> TensorDictBase:
        f32 = torch.float32
        stamp = point.stamp if np.isfinite(point.stamp) else self._last_stamp
        self._last_stamp = stamp
        target = bias_at(self._source, stamp) / self.stats.bias_std
        live_kf = point.live and point.kind == "keyframe"
        live_lc = point.live and point.kind != "keyframe"
        out: dict[str, torch.Tensor] = {
            "imu": torch.as_tensor(point.imu),
            "imu_mask": torch.as_tensor(point.imu_mask),
            "context": torch.as_tensor(point.context),
            "action_mask": torch.tensor([live_kf, live_lc]),
            "bias_target": torch.as_tensor(target, dtype=f32),
            "reward_keyframe": torch.tensor([r_kf], dtype=f32),
            "reward_loop": torch.tensor([r_lc], dtype=f32),
            "done": torch.tensor([done]),
            "terminated": torch.tensor([done and not truncated]),
            "truncated": torch.tensor([truncated]),
        }
        if with_reward:
            out["reward"] = torch.tensor([r_kf + r_lc], dtype=f32)
        return TensorDict(out, batch_size=torch.Size([]), device=self.device)

    def record(self) -> dict[str, Any]:
        """What a checkpoint keeps for deployment (:func:`gate_record`)."""
        return gate_record(self)


def point_rewards(
    point: DecisionPoint,
    keep: bool,
    trigger: bool,
    outcome: Mapping[str, Any] | None,
    drift_m: float,
    reward: KeyframeRewardConfig,
    stats: ObservationStats,
    accuracy_weight: float = 0.0,
) -> tuple[float, float, bool | None]:
    """(r^kf, r^lc, V) of one point's step: on a live keyframe point the paper's r^kf for the
    action ``keep``, standardised; on a live loop point r^lc for ``trigger`` and the
    verification's ``outcome`` (``None``: none ran), standardised; zero on a forced point; with
    ``accuracy_weight`` every keyframe point's r^kf also gets −weight · ``drift_m`` (ours). Both
    clipped to ±``reward.r_max``."""
    clip = reward.r_max
    r_kf = r_lc = 0.0
    verified = None
    if point.kind == "keyframe":
        if accuracy_weight > 0:
            # our addition (off by default, the paper's reward alone): the drift the sweep
            # added, on every keyframe point, so that the value function carries it back to
            # the decisions that caused it
            r_kf = -accuracy_weight * drift_m
        if point.live:
            raw = reward.keyframe_reward(keep, point.motion_m, point.motion_rad, point.quality)
            r_kf += _standardise(raw, stats.reward_keyframe, None)
    elif point.live:
        verified = bool(outcome is not None and outcome["accepted"])
        raw = reward.loop_reward(trigger and outcome is not None, verified)
        r_lc = _standardise(raw, stats.reward_loop, None)
    if clip is not None:
        r_kf, r_lc = float(np.clip(r_kf, -clip, clip)), float(np.clip(r_lc, -clip, clip))
    return r_kf, r_lc, verified


def _standardise(raw: float, mean_std: tuple[float, float], clip: float | None) -> float:
    value = (raw - mean_std[0]) / max(mean_std[1], 1e-9)
    return value if clip is None else float(np.clip(value, -clip, clip))


@env_traits("imu", "imu_mask", "context", "action_mask", "bias_target", action=ActionKind.binary)
@domains(
    max_sweeps=at_least(1),
    stats_sweeps=at_least(1),
    max_steps=at_least(1),
    accuracy_weight=NON_NEGATIVE,
)
def make_lio_gate_env(
    drives: Sequence[str] = ("outputs/train_drives/04s1",),
    stats_path: str | None = None,
    reward: KeyframeRewardConfig | None = None,
    *,
    max_sweeps: int | None = 700,
    max_steps: int | None = None,
    stats_sweeps: int | None = None,
    accuracy_weight: float = 0.0,
    gate: Mapping[str, Any] | None = None,
    lio: Mapping[str, Any] | None = None,
    seed: int = 0,
    device: str = "cpu",
) -> LioGateEnv:
    """:class:`LioGateEnv` over ``drives`` (see :func:`load_sources`), ``gate`` and ``lio``
    overriding fields of :class:`~adaptive_slam.lio.gate.GateConfig` and
    :class:`~adaptive_slam.lio.slam.LioConfig`. The fixed standardisation statistics are read
    from ``stats_path`` when that file exists, else computed over the first ``stats_sweeps``
    sweeps of every drive (``None``: all, so that the revisits' loop cues are in) with H
    deciding and written there (``stats_path`` ``None``: not written). ``accuracy_weight``
    (per metre; 0, the default, is the paper's reward alone): our addition to r^kf, the growth
    of the sweep's position error against the simulator's ground truth at every keyframe point
    (training only), so that the keyframe head sees what its decisions do to the drift."""
    if reward is not None and not isinstance(reward, KeyframeRewardConfig):
        raise ConfigError(
            f"env.reward: the LIO gate env takes a KeyframeRewardConfig (reward=lio_gate), "
            f"got {type(reward).__name__}"
        )
    gate_cfg = build_dataclass(GateConfig, dict(gate or {}), prefix="env.gate")
    lio_cfg = build_dataclass(LioConfig, dict(lio or {}), prefix="env.lio")
    reward_cfg = reward or LIO_REWARD
    sources = load_sources(list(drives))
    path = None if stats_path is None else Path(stats_path)
    if path is not None and path.exists():
        stats = ObservationStats.load(path)
    else:
        stats = compute_statistics(sources, lio_cfg, gate_cfg, reward_cfg, stats_sweeps)
        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
            stats.save(path)
    env = LioGateEnv(
        sources,
        stats,
        lio=lio_cfg,
        gate=gate_cfg,
        reward=reward_cfg,
        max_sweeps=max_sweeps,
        max_steps=max_steps,
        accuracy_weight=accuracy_weight,
        device=device,
    )
    env.set_seed(seed)
    return env


def gate_record(env: LioGateEnv) -> dict[str, Any]:
    """What a checkpoint keeps of its env for deployment: the statistics and the gate
    settings (JSON-ready)."""
    from dataclasses import asdict

    return {"stats": env.stats.to_json(), "gate": asdict(env.gate)}


def gate_from_record(
    record: Mapping[str, Any], origin: str | Path = "checkpoint", **overrides: Any
) -> tuple[ObservationStats, GateConfig]:
    """The statistics and gate settings of :func:`gate_record` (``overrides``: fields of the
    gate settings, e.g. the heads of an ablation row or a calibrated τ)."""
    if "stats" not in record or "gate" not in record:
        raise InputFormatError(origin, None, "holds no gate record (statistics, gate settings)")
    stats = ObservationStats.from_json(record["stats"], origin)
    g = dict(record["gate"])
    for key in ("bias_jump", "bias_clip", "bias_prior_sigmas"):
        g[key] = tuple(g[key])
    return stats, replace(GateConfig(**g), **overrides)
