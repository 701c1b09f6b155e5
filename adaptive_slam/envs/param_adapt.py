"""The racing paper's parameter-adaptation MDP (Sec. II-B) around any pipeline, as a TorchRL env.

One step: the action a ∈ [−1, 1]^k moves each controlled parameter by its step size, θ ← clamp(θ
+ step ⊙ a) ("a parameter update before every scan"), the pipeline processes the next scan, and
the reward follows from its stats record and the previous one (:func:`racing_reward`). The state
is the paper's pose + constrainability score, here [pose feature, score, parameters]:

* pose feature (``pose_obs``): the pose increment since the previous step in the previous pose's
  frame (``"increment"``: [dx, dy, dθ] for SE(2), [dx, dy, dz, rotation vector] for SE(3)), the
  same divided by the time between the two scans (``"velocity"``, from the source's
  ``info['timestamp']``; per step when the source gives no times), or nothing (``"none"``);
* score (``context``): the constrainability score c ∈ [0, 1]^k (``"constrainability"``), or the
  raw, unscaled eigenvalues of H = JᵀJ (``"eigenvalues"``, the paper's baseline context; their
  scale grows with the number of points and, for the rotation, with the squared range);
* parameters (``include_params_in_obs``): the controlled parameters mapped to [−1, 1] over their
  safe ranges — incremental actions mean the policy must know where inside the ranges it is.

With ``imu_window`` (a source with an IMU, :class:`ImuWindowSource`: the race track's simulated
100 Hz IMU) the state also comes as the two token types of the shared temporal encoder
(``modules.SharedTemporalEncoder``): ``imu`` (imu_window, 6) the IMU samples [acc (3) m/s², gyro
(3) rad/s, sensor frame] taken since the previous scan (newest last, left-padded, at most
``imu_window`` of them), ``imu_mask`` (imu_window,) True on valid rows, and ``context`` the score
followed by the parameter feature (score_dim + n_params). IMU samples are measurements (noise
and bias included), never ground truth.

Ground truth never enters the observation or the reward. It is exposed for loggers in
:attr:`ParamAdaptEnv.last_info` and, with ``info_keys=True``, in the tensordict under ``("info",
...)`` (reward terms, skip / health flags, the ground-truth position error); controllers must not
read ``("info", ...)``.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Sequence
from enum import Enum
from typing import Any, Protocol, runtime_checkable

import numpy as np
import torch
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from adaptive_slam.config_build import enum_value
from adaptive_slam.envs.reward import (
    GAP_KEY,
    TERM_KEYS,
    RewardConfig,
    check_gap_source,
    racing_reward,
)
from adaptive_slam.envs.sources import ScanSource
from adaptive_slam.errors import ConfigError
from adaptive_slam.geometry import se2, se3
from adaptive_slam.pipeline import ParamSpec, Pipeline, StepResult

log = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]


class Context(str, Enum):
    """The score in the state (``context=``): the constrainability score c ∈ [0, 1]^k, or the raw
    eigenvalues of JᵀJ (the racing paper's baseline)."""

    constrainability = "constrainability"
    eigenvalues = "eigenvalues"


class PoseObs(str, Enum):
    """The pose feature of the state (``pose_obs=``): the increment since the previous scan, the
    same per second, or none."""

    increment = "increment"
    velocity = "velocity"
    none = "none"


@runtime_checkable
class ImuWindowSource(Protocol):
    """A scan source with an IMU: ``imu_samples(t0, t1)`` the samples with time in (t0, t1] as a
    (K, 6) array [acc, gyro] (``t0`` ``None``: none before ``t1``'s scan period)."""

    def imu_samples(self, t0: float | None, t1: float) -> FloatArray: ...


#: Width of one IMU token: specific force (3) and turn rate (3).
IMU_TOKEN_DIM = 6

#: The scalar float32 entries under ``("info", ...)`` when ``info_keys=True``: the reward terms,
#: ``skipped`` and ``healthy`` (0 / 1) and ``position_error_m`` (NaN without ground truth).
INFO_KEYS: tuple[str, ...] = (*TERM_KEYS, "skipped", "healthy", "position_error_m")

_CONTEXT_KEYS = {
    Context.constrainability.value: "constrainability",
    Context.eigenvalues.value: "hessian_eigenvalues",
}


def _as_matrix(pose: Any) -> FloatArray:
    """A pose as a homogeneous matrix: SE(2) [x, y, θ] → 3×3; SE(3) 4×4 as is, or a 6-vector
    [x, y, z, rotation vector] → 4×4."""
    p = np.asarray(pose, dtype=float)
    if p.shape == (3,):
        return se2.to_matrix(p)
    if p.shape in ((3, 3), (4, 4)):
        return p
    if p.shape == (6,):
        return se3.make_pose(Rotation.from_rotvec(p[3:]).as_matrix(), p[:3])
    raise ConfigError(f"unsupported pose shape {p.shape}: expected (3,), (4, 4) or (6,)")


def pose_increment(prev: Any, pose: Any) -> FloatArray:
    """The pose of ``pose`` in the frame of ``prev``: [dx, dy, dθ] (3,) for SE(2) poses, [dx, dy,
    dz, rotation vector] (6,) for SE(3) poses."""
    a, b = _as_matrix(prev), _as_matrix(pose)
    rel = np.linalg.solve(a, b)
    if rel.shape == (3, 3):
        return np.array([rel[0, 2], rel[1, 2], math.atan2(rel[1, 0], rel[0, 0])])
    return np.concatenate([rel[:3, 3], Rotation.from_matrix(rel[:3, :3]).as_rotvec()])


class ParamAdaptEnv(EnvBase):
    """The parameter-adaptation MDP on any :class:`~adaptive_slam.pipeline.Pipeline` whose stats
    follow the common schema and which declares ``score_dim`` and ``pose_dim``.

    ``pipeline_factory(source)`` builds a fresh pipeline at every reset, after ``source.reset``
    (a localizer may initialise from ``source.initial_pose()``); one is built in ``__init__`` to
    read ``param_space``, ``score_dim`` and ``pose_dim``. ``param_names`` picks the controlled
    parameters (default: all of ``param_space``); they persist across episodes when
    ``carry_params`` (online adaptation in deployment never restarts from defaults), else every
    episode starts from the factory's values. Integer parameters keep a fractional value in the
    env, so small actions accumulate, and the pipeline gets it rounded. ``reset`` processes the
    episode's first scan (its stats give the first observation; the first step's reward has no
    previous record, so r_res = r_const = 0); an episode is truncated when the source is exhausted
    or after ``max_steps`` steps (the env reads one scan ahead to know). A skipped scan gives
    reward 0 and repeats the pose feature and score. Non-finite stats make an invalid step
    (reward −clip, counted). Episode ``e`` after ``set_seed(s)`` uses source seed ``s + e``.
    ``align_gt`` (default: for SE(2) poses) aligns the estimate to ground truth at the episode's
    first pose before the position error is taken (a 2D SLAM starts at its own origin); SE(3)
    sources give ground truth in the estimate's frame.

    Specs: ``observation`` (pose_dim·[pose_obs ≠ none] + score_dim + n_extra + n_params·[include])
    float32, with ``imu_window`` also ``imu`` (imu_window, 6), ``imu_mask`` (imu_window,) bool
    and ``context`` (score_dim + n_extra + n_params; n_extra = len(extra_context), the scalar
    stats appended to the score), ``action`` in [−1, 1]^n_params, ``reward`` (1,),
    ``done`` / ``terminated`` / ``truncated`` (1,) bool, and with ``info_keys`` the
    :data:`INFO_KEYS` scalars under ``"info"``.
    """

    def __init__(
        self,
        pipeline_factory: Callable[[ScanSource], Pipeline],
        source: ScanSource,
        reward: RewardConfig | None = None,
        *,
        context: Context | str = Context.constrainability,
        pose_obs: PoseObs | str = PoseObs.increment,
        param_names: Sequence[str] | None = None,
        carry_params: bool = True,
        max_steps: int | None = None,
        include_params_in_obs: bool = True,
        info_keys: bool = False,
        align_gt: bool | None = None,
        seed: int | None = None,
        device: str | torch.device = "cpu",
        fail_threshold_m: float | None = None,
        imu_window: int | None = None,
        extra_context: Sequence[str] = (),
    ) -> None:
        super().__init__(device=device, batch_size=torch.Size([]))
        # evaluation protocol only: an episode (a lap) whose ground-truth position error exceeds
        # this is truncated — it never enters an observation or a reward
        self.fail_threshold_m = fail_threshold_m
        context = enum_value(Context, context, "context")
        pose_obs = enum_value(PoseObs, pose_obs, "pose_obs")
        if max_steps is not None and max_steps < 1:
            raise ConfigError(f"max_steps must be >= 1 or None, got {max_steps}")
        if imu_window is not None:
            if imu_window < 1:
                raise ConfigError(f"imu_window must be >= 1 or None, got {imu_window}")
            if not isinstance(source, ImuWindowSource):
                raise ConfigError(f"imu_window: the scan source {type(source).__name__} has no IMU")
        self.imu_window = imu_window
        # scalar stats of the pipeline appended to the score in the state (ground-truth-free
        # signals such as the race env's along-track checks; NaN, "not available yet", reads 0)
        self.extra_context = tuple(str(k) for k in extra_context)
        if len(set(self.extra_context)) != len(self.extra_context):
            raise ConfigError(f"extra_context must be distinct, got {list(self.extra_context)}")
        self.pipeline_factory = pipeline_factory
        self.source = source
        self.reward_config = reward or RewardConfig()
        self.context = context
        self.pose_obs = pose_obs
        self.carry_params = carry_params
        self.max_steps = max_steps
        self.include_params_in_obs = include_params_in_obs
        self.info_keys = info_keys

        source.reset(None)
        self.pipeline: Pipeline = pipeline_factory(source)
        self._fresh_source = True  # the probe's reset serves as the first unseeded episode's
        self.score_dim = self._dim("score_dim")
        self.pose_dim = self._dim("pose_dim")
        self.align_gt = self.pose_dim == 3 if align_gt is None else align_gt
        self.param_specs = self._select_params(param_names)
        params = self.pipeline.params
        self._theta = {s.name: float(params[s.name]) for s in self.param_specs}
        self._applied = dict(self._theta)

        self._next_seed: int | None = None
        self._pending: tuple[Any, dict[str, Any]] | None = None
        self._prev_stats: dict[str, Any] | None = None
        self._prev_pose: Any = None
        self._prev_time: float | None = None
        self._pose_feature = np.zeros(self._pose_feature_dim)
        self._score = np.zeros(self._state_score_dim)
        self._imu_time: float | None = None  # the end of the last IMU window
        self._imu_tokens = np.zeros((imu_window or 0, IMU_TOKEN_DIM))
        self._imu_valid = np.zeros(imu_window or 0, dtype=bool)
        self._gt_anchor: FloatArray | None = None
        self._episode_steps = 0
        self.last_info: dict[str, Any] = {}
        self.counters = dict.fromkeys(
            (
                "n_episodes",
                "n_steps",
                "n_skipped",
                "n_invalid",
                "n_clamped",
                "n_nonfinite_actions",
                "n_nonfinite_obs",
                "n_failed_episodes",
            ),
            0,
        )
        self._make_specs()
        if seed is not None:
            self.set_seed(seed)

    # --- construction ----------------------------------------------------------------------------
    def _dim(self, name: str) -> int:
        value = getattr(self.pipeline, name, None)
        if not isinstance(value, int) or value < 1:
            raise ConfigError(
                f"pipeline {type(self.pipeline).__name__} must declare a positive int {name}, "
                f"got {value!r}"
            )
        return value

    def _select_params(self, names: Sequence[str] | None) -> tuple[ParamSpec, ...]:
        space = {s.name: s for s in self.pipeline.param_space}
        if names is None:
            return tuple(self.pipeline.param_space)
        names = list(names)
        unknown = [n for n in names if n not in space]
        if unknown:
            raise ConfigError(
                f"param_names {unknown} not in the pipeline's param_space: {', '.join(space)}"
            )
        if len(set(names)) != len(names) or not names:
            raise ConfigError(f"param_names must be non-empty and distinct, got {names}")
        return tuple(space[n] for n in names)

    @property
    def _pose_feature_dim(self) -> int:
        return 0 if self.pose_obs == "none" else self.pose_dim

    @property
    def _state_score_dim(self) -> int:
        """The score's entries in the state: the pipeline's score and the ``extra_context``."""
        return self.score_dim + len(self.extra_context)

    @property
    def obs_dim(self) -> int:
        """Length of the ``observation`` vector."""
        n_params = len(self.param_specs) if self.include_params_in_obs else 0
        return self._pose_feature_dim + self._state_score_dim + n_params

    def _make_specs(self) -> None:
        dev = self.device
        obs: dict[str, Any] = {
            "observation": Unbounded(shape=(self.obs_dim,), dtype=torch.float32, device=dev)
        }
        if self.imu_window is not None:
            obs["imu"] = Unbounded(
                shape=(self.imu_window, IMU_TOKEN_DIM), dtype=torch.float32, device=dev
            )
            obs["imu_mask"] = Categorical(
                n=2, shape=(self.imu_window,), dtype=torch.bool, device=dev
            )
            obs["context"] = Unbounded(
                shape=(self._state_score_dim + len(self.param_specs),),
                dtype=torch.float32,
                device=dev,
            )
        if self.info_keys:
            obs["info"] = Composite(
                {k: Unbounded(shape=(), dtype=torch.float32, device=dev) for k in INFO_KEYS},
                shape=(),
            )
        self.observation_spec = Composite(obs, shape=())
        k = len(self.param_specs)
        self.action_spec = Bounded(low=-1.0, high=1.0, shape=(k,), dtype=torch.float32, device=dev)
        self.reward_spec = Unbounded(shape=(1,), dtype=torch.float32, device=dev)
        flag = Categorical(n=2, shape=(1,), dtype=torch.bool, device=dev)
        self.done_spec = Composite(
            done=flag.clone(), terminated=flag.clone(), truncated=flag.clone(), shape=()
        )

    # --- TorchRL interface -----------------------------------------------------------------------
    def _set_seed(self, seed: int | None) -> None:
        self._next_seed = seed

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs: Any) -> TensorDictBase:
        seed = self._next_seed
        if seed is not None:
            self._next_seed = seed + 1
        if not (self._fresh_source and seed is None):
            self.source.reset(seed)
            self.pipeline = self.pipeline_factory(self.source)
        self._fresh_source = False
        self._init_params()
        first = self.source.next()
        self._pending = self.source.next()
        if first is None or self._pending is None:
            raise ConfigError("the scan source yields fewer than 2 scans in an episode")
        self.counters["n_episodes"] += 1
        self._episode_steps = 0
        self._prev_stats = None
        self._pose_feature = np.zeros(self._pose_feature_dim)
        self._score = np.zeros(self._state_score_dim)
        scan, info = first
        result = self.pipeline.step(scan)
        # a reward term on a stat this pipeline does not report: refused on the first scan
        check_gap_source(
            self.reward_config.w_gap,
            GAP_KEY in result.stats,
            f"a pipeline that reports {GAP_KEY!r}",
        )
        self._prev_pose = result.pose
        self._prev_time = _timestamp(info)
        self._score = self._read_score(result.stats)
        self._imu_time = None
        self._update_imu(info)
        self._gt_anchor = None
        error = self._position_error(result.pose, info, first_pose=True)
        terms = dict.fromkeys(TERM_KEYS, 0.0)
        self._record(result, info, terms, error, [])
        out = TensorDict(self._observation(), batch_size=())
        flag = torch.zeros(1, dtype=torch.bool, device=self.device)
        out.update({"done": flag, "terminated": flag.clone(), "truncated": flag.clone()})
        if self.info_keys:
            out["info"] = self._info_td(terms, result, error)
        return out

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        if self._pending is None:
            raise ConfigError("step() after the end of the episode; call reset()")
        clamped = self._apply_action(tensordict.get("action"))
        scan, info = self._pending
        result = self.pipeline.step(scan)
        self._pending = self.source.next()
        self._episode_steps += 1
        self.counters["n_steps"] += 1
        stats = result.stats
        if result.skipped:
            self.counters["n_skipped"] += 1
            reward, terms = 0.0, dict.fromkeys(TERM_KEYS, 0.0)
        else:
            reward, terms = racing_reward(self._prev_stats, stats, self.reward_config)
            if terms["invalid"]:
                self.counters["n_invalid"] += 1
            else:
                self._prev_stats = stats
            self._update_state(result, info)
        self._update_imu(info)
        error = self._position_error(result.pose, info)
        self._record(result, info, terms, error, clamped)
        failed = (
            self.fail_threshold_m is not None
            and error is not None
            and error > self.fail_threshold_m
        )
        if failed:
            self.counters["n_failed_episodes"] += 1
        self.last_info["failed"] = failed
        truncated = (
            failed
            or self._pending is None
            or (self.max_steps is not None and self._episode_steps >= self.max_steps)
        )
        dev = self.device
        out = TensorDict(
            {
                **self._observation(),
                "reward": torch.tensor([reward], dtype=torch.float32, device=dev),
                "done": torch.tensor([truncated], dtype=torch.bool, device=dev),
                "terminated": torch.zeros(1, dtype=torch.bool, device=dev),
                "truncated": torch.tensor([truncated], dtype=torch.bool, device=dev),
            },
            batch_size=(),
        )
        if self.info_keys:
            out["info"] = self._info_td(terms, result, error)
        return out

    # --- internals -------------------------------------------------------------------------------
    def _init_params(self) -> None:
        """Carry the controlled parameters into the new pipeline, or adopt its defaults."""
        params = self.pipeline.params
        if not self.carry_params:
            self._theta = {s.name: float(params[s.name]) for s in self.param_specs}
            self._applied = dict(self._theta)
            return
        wanted = {s.name: _rounded(s, self._theta[s.name]) for s in self.param_specs}
        changed = {n: v for n, v in wanted.items() if v != float(params[n])}
        applied = self.pipeline.set_params(**changed) if changed else {}
        self._applied = {n: float(applied.get(n, params[n])) for n in wanted}

    def _apply_action(self, action: torch.Tensor) -> list[str]:
        """θ ← clamp(θ + step ⊙ a) for the controlled parameters; returns the names whose request
        fell outside the safe range. Only changed values reach ``set_params`` (a Slam2D rebuilds
        its local map when ``local_map_keyframes`` is set)."""
        a = action.detach().to("cpu", torch.float64).numpy().reshape(-1)
        if not np.all(np.isfinite(a)):
            # a controller bug should not kill a long run: no move on those parameters
            self.counters["n_nonfinite_actions"] += 1
            log.warning("non-finite action %s treated as 0", a)
            a = np.nan_to_num(a, nan=0.0, posinf=0.0, neginf=0.0)
        a = np.clip(a, -1.0, 1.0)
        clamped: list[str] = []
        requests: dict[str, float] = {}
        for spec, a_i in zip(self.param_specs, a, strict=True):
            requested = self._theta[spec.name] + spec.step * float(a_i)  # Δθ = step ⊙ a
            value = min(max(requested, spec.low), spec.high)
            if value != requested:
                clamped.append(spec.name)
                self.counters["n_clamped"] += 1
                log.debug(
                    "%s=%s outside [%s, %s]; clamped", spec.name, requested, spec.low, spec.high
                )
            self._theta[spec.name] = value
            target = _rounded(spec, value)
            if target != self._applied[spec.name]:
                requests[spec.name] = target
        if requests:
            self._applied.update(self.pipeline.set_params(**requests))
        return clamped

    def _read_score(self, stats: dict[str, Any]) -> FloatArray:
        key = _CONTEXT_KEYS[self.context]
        if key not in stats:
            raise ConfigError(f"the pipeline's stats lack {key!r} (context={self.context!r})")
        score = np.asarray(stats[key], dtype=float).reshape(-1)
        if score.shape != (self.score_dim,):
            raise ConfigError(
                f"stats[{key!r}] has shape {score.shape}; the pipeline declares "
                f"score_dim={self.score_dim}"
            )
        if not self.extra_context:
            return score
        extra = np.zeros(len(self.extra_context))
        for i, name in enumerate(self.extra_context):
            if name not in stats:
                raise ConfigError(f"extra_context: the pipeline's stats lack {name!r}")
            value = float(stats[name])
            extra[i] = value if np.isfinite(value) else 0.0
        return np.concatenate([score, extra])

    def _update_state(self, result: StepResult, info: dict[str, Any]) -> None:
        self._score = self._read_score(result.stats)
        t = _timestamp(info)
        if not np.all(np.isfinite(np.asarray(result.pose, dtype=float))):
            return  # keep the last finite pose as the reference of the next increment
        if self.pose_obs != "none":
            inc = pose_increment(self._prev_pose, result.pose)
            if self.pose_obs == "velocity":
                dt = None if t is None or self._prev_time is None else t - self._prev_time
                inc = inc / dt if dt is not None and dt > 0 else inc
            self._pose_feature = inc
        self._prev_pose = result.pose
        self._prev_time = t

    def _params_feature(self) -> FloatArray:
        out = np.zeros(len(self.param_specs))
        for i, s in enumerate(self.param_specs):
            span = s.high - s.low
            out[i] = 2.0 * (self._theta[s.name] - s.low) / span - 1.0 if span > 0 else 0.0
        return out

    def _update_imu(self, info: dict[str, Any]) -> None:
        """The IMU window: the samples since the previous scan's time, newest last."""
        if self.imu_window is None:
            return
        t = _timestamp(info)
        if t is None:
            raise ConfigError("imu_window: the scan source gives no 'timestamp' to cut IMU windows")
        assert isinstance(self.source, ImuWindowSource)
        samples = np.asarray(self.source.imu_samples(self._imu_time, t), dtype=float)
        samples = samples.reshape(-1, IMU_TOKEN_DIM)[-self.imu_window :]
        n = len(samples)
        self._imu_tokens = np.zeros((self.imu_window, IMU_TOKEN_DIM))
        self._imu_valid = np.zeros(self.imu_window, dtype=bool)
        if n:
            self._imu_tokens[-n:] = samples
            self._imu_valid[-n:] = True
        self._imu_time = t

    def _finite(self, values: FloatArray) -> FloatArray:
        if not np.all(np.isfinite(values)):
            self.counters["n_nonfinite_obs"] += 1
            values = np.nan_to_num(values, nan=0.0, posinf=0.0, neginf=0.0)
        return values

    def _observation(self) -> dict[str, torch.Tensor]:
        dev = self.device
        params = self._params_feature()
        parts = [self._pose_feature, self._score]
        if self.include_params_in_obs:
            parts.append(params)
        obs = self._finite(np.concatenate(parts))
        out = {"observation": torch.as_tensor(obs, dtype=torch.float32, device=dev)}
        if self.imu_window is not None:
            context = self._finite(np.concatenate([self._score, params]))
            tokens = self._finite(self._imu_tokens)
            out["imu"] = torch.as_tensor(tokens, dtype=torch.float32, device=dev)
            out["imu_mask"] = torch.as_tensor(self._imu_valid, device=dev)
            out["context"] = torch.as_tensor(context, dtype=torch.float32, device=dev)
        return out

    def _position_error(
        self, pose: Any, info: dict[str, Any], first_pose: bool = False
    ) -> float | None:
        """‖p_est − p_gt‖ in metres (after the first-pose alignment when ``align_gt``), or
        ``None`` without ground truth."""
        gt = info.get("gt_pose")
        if gt is None:
            return None
        est_m, gt_m = _as_matrix(pose), _as_matrix(gt)
        if est_m.shape != gt_m.shape:
            raise ConfigError(f"gt_pose shape {np.shape(gt)} does not match the pose's")
        if self.align_gt:
            if first_pose or self._gt_anchor is None:
                self._gt_anchor = gt_m @ np.linalg.inv(est_m)  # maps the estimate onto gt
            est_m = self._gt_anchor @ est_m
        d = est_m.shape[0] - 1
        return float(np.linalg.norm(est_m[:d, d] - gt_m[:d, d]))

    def _record(
        self,
        result: StepResult,
        info: dict[str, Any],
        terms: dict[str, float],
        error: float | None,
        clamped: list[str],
    ) -> None:
        self.last_info = {
            "step": self._episode_steps,
            "stats": result.stats,
            "skipped": result.skipped,
            "pose": np.asarray(result.pose).copy(),
            "params": self.pipeline.params,
            "reward_terms": terms,
            "clamped": clamped,
            "source_info": info,
            "gt_pose": info.get("gt_pose"),
            "position_error_m": error,
        }

    def _info_td(
        self, terms: dict[str, float], result: StepResult, error: float | None
    ) -> TensorDict:
        values = dict(terms)
        values["skipped"] = float(result.skipped)
        values["healthy"] = float(bool(result.stats.get("healthy", False)))
        values["position_error_m"] = math.nan if error is None else error
        return TensorDict(
            {
                k: torch.tensor(values[k], dtype=torch.float32, device=self.device)
                for k in INFO_KEYS
            },
            batch_size=(),
        )


def _rounded(spec: ParamSpec, value: float) -> float:
    return float(round(value)) if spec.integer else float(value)


def _timestamp(info: dict[str, Any]) -> float | None:
    t = info.get("timestamp")
    return float(t) if t is not None and math.isfinite(float(t)) else None
