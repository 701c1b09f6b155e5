"""Dataclass schemas of the ``adaptive-slam train`` config tree, stored in Hydra's ConfigStore.

Every option of a group starts its defaults list with its schema (``controller/sac.yaml`` →
``/controller/sac_schema@controller``), so OmegaConf checks each key and type while Hydra merges
the files and the command line: a misspelt key (``controller.algorithm.batchsize=8``) or a wrong
type (``trainer.total_steps=many``) stops ``adaptive-slam train`` before any work, with a message
naming the full key. Fields are :data:`~omegaconf.MISSING` where the YAML must give the value, so
each YAML file shows every setting of its option. :func:`check_keys` catches what the merge lets
through (keys added with ``+key=value``).

Choices are enums, so that a wrong choice is refused at compose time too. Network sizes are not
here: the trainers read them from the env's specs at build time (``_partial_: true`` nodes).

Numeric fields carry their domain (:func:`num`: ``ge`` / ``gt`` / ``le`` / ``lt`` bounds, finite
unless ``inf_ok``; a list field's bounds hold for each item) and every float of a node must be
finite; :func:`check_values` refuses a value outside it naming the dotted key
(``trainer.total_steps=-5: must be >= 1``).
"""

from __future__ import annotations

import dataclasses
import math
import operator
from dataclasses import dataclass, field
from enum import Enum
from typing import Any

from hydra.core.config_store import ConfigStore
from omegaconf import MISSING, DictConfig, OmegaConf

from adaptive_slam.envs.param_adapt import Context, PoseObs
from adaptive_slam.errors import ConfigError

from .sac_online import Network

__all__ = [
    "Context",
    "CsvLoggerSchema",
    "KeyframeEnvSchema",
    "KeyframeRewardSchema",
    "Learner",
    "OnlineTrainerSchema",
    "ParamEnvSchema",
    "PoseObs",
    "PpoAlgorithmSchema",
    "PpoControllerSchema",
    "PpoTrainerSchema",
    "RaceEnvSchema",
    "RacingRewardSchema",
    "SacAlgorithmSchema",
    "SacControllerSchema",
    "SharedTemporalEncoderSchema",
    "StaticAlgorithmSchema",
    "StaticControllerSchema",
    "TimeSource",
    "TrainSchema",
    "check_keys",
    "check_values",
    "num",
    "register_configs",
]


def num(
    default: Any = MISSING,
    *,
    ge: float | None = None,
    gt: float | None = None,
    le: float | None = None,
    lt: float | None = None,
    inf_ok: bool = False,
) -> Any:
    """A dataclass field with its numeric domain in ``metadata["domain"]`` (see
    :func:`check_values`); ``None`` values of an optional field are always accepted."""
    domain = {"ge": ge, "gt": gt, "le": le, "lt": lt, "inf_ok": inf_ok}
    return field(default=default, metadata={"domain": domain})


_BOUNDS = (
    ("ge", ">=", operator.ge),
    ("gt", ">", operator.gt),
    ("le", "<=", operator.le),
    ("lt", "<", operator.lt),
)


class TimeSource(str, Enum):
    """Where the reward's ICP time T comes from (``RewardConfig.time_source``)."""

    wall = "wall"
    compute_cost = "compute_cost"


class Learner(str, Enum):
    """Where SAC's gradient steps run (``SacConfig.learner``)."""

    inline = "inline"
    thread = "thread"


# --- env/ ---------------------------------------------------------------------------------------
@dataclass
class ParamEnvSchema:
    """``env/slam2d_params``: :func:`adaptive_slam.envs.factories.make_slam2d_param_env`."""

    _target_: str = "adaptive_slam.envs.factories.make_slam2d_param_env"
    seed: int = MISSING
    max_scans: int | None = num(ge=2)
    max_steps: int | None = num(ge=1)
    reward: Any = MISSING
    context: Context = MISSING
    world_seed: int = MISSING
    pose_obs: PoseObs = MISSING
    param_names: list[str] | None = MISSING
    carry_params: bool = MISSING
    include_params_in_obs: bool = MISSING
    info_keys: bool = MISSING
    slam: dict[str, Any] = field(default_factory=dict)
    device: str = MISSING


@dataclass
class KeyframeEnvSchema:
    """``env/slam2d_keyframe``: :func:`adaptive_slam.envs.factories.make_slam2d_keyframe_env`."""

    _target_: str = "adaptive_slam.envs.factories.make_slam2d_keyframe_env"
    seed: int = MISSING
    max_scans: int | None = num(ge=2)
    max_steps: int | None = num(ge=1)
    reward: Any = MISSING
    world_seed: int = MISSING
    t_max: int = num(ge=1)
    max_keyframe_gap_m: float | None = num(gt=0)
    max_keyframe_gap_rad: float | None = num(gt=0)
    two_stage: bool = MISSING
    slam: dict[str, Any] = field(default_factory=dict)
    device: str = MISSING


@dataclass
class RaceEnvSchema:
    """``env/race``: :func:`adaptive_slam.envs.race.make_race_env`."""

    _target_: str = "adaptive_slam.envs.race.make_race_env"
    track: str = MISSING
    frontend: Any = MISSING  # the env/frontend group's node, checked by FrontEndConfig
    reward: Any = MISSING
    context: Context = MISSING
    seed: int = MISSING
    laps: int = num(ge=1)
    scenario: dict[str, Any] | None = MISSING
    max_steps: int | None = num(ge=1)
    map_cache: str | None = MISSING
    pose_obs: PoseObs = MISSING
    standstill_s: float = num(ge=0)
    param_names: list[str] | None = MISSING
    imu_window: int = num(16, ge=1)


# --- reward/ ------------------------------------------------------------------------------------
@dataclass
class RacingRewardSchema:
    """``reward/racing``, ``reward/slam2d``: :class:`adaptive_slam.envs.reward.RewardConfig`."""

    _target_: str = "adaptive_slam.envs.reward.RewardConfig"
    w_res: float = num()
    icp_budget_ms: float = num()
    k_icp: float = num()
    n_low: float = num(ge=0)
    p_low: float = num()
    time_source: TimeSource = MISSING
    cost_to_ms: float = num(ge=0)
    clip: float = num(gt=0)


@dataclass
class KeyframeRewardSchema:
    """``reward/keyframe``: :class:`adaptive_slam.envs.keyframe_gate.KeyframeRewardConfig`."""

    _target_: str = "adaptive_slam.envs.keyframe_gate.KeyframeRewardConfig"
    alpha1: float = MISSING
    alpha2: float = MISSING
    alpha3: float = MISSING
    alpha4: float = MISSING
    closure_reward: float = MISSING
    beta: float = MISSING
    keyframes_per_m: float | None = MISSING
    over_budget_penalty: float = MISSING
    r_max: float | None = MISSING


# --- controller/ --------------------------------------------------------------------------------
@dataclass
class SacAlgorithmSchema:
    """SAC's hyper-parameters: :class:`adaptive_slam.trainers.sac_online.SacConfig` less the run's
    ``seed`` / ``device`` (top level) and ``checkpoint_every`` / ``num_threads`` (trainer)."""

    _target_: str = "adaptive_slam.trainers.sac_online.SacConfig"
    batch_size: int = num(ge=1)
    buffer_size: int = num(ge=1)
    actor_lr: float = num(gt=0)
    critic_lr: float = num(gt=0)
    alpha_lr: float = num(gt=0)
    gamma: float = num(ge=0, le=1)
    tau: float = num(gt=0, le=1)
    init_alpha: float = num(gt=0)
    target_entropy: str = MISSING  # "auto" or a number
    hidden: list[int] = num(ge=1)
    utd_ratio: float = num(ge=0)
    learner: Learner = MISSING
    publish_every: int = num(ge=1)
    warm_start_steps: int = num(ge=0)
    warm_start_action: str = MISSING
    learning_starts: int = num(ge=1)
    random_steps: int = num(ge=0)
    deterministic_eval: bool = MISSING
    loss_function: str = MISSING
    network: Network = Network.mlp
    d_model: int = num(64, ge=1)
    n_heads: int = num(4, ge=1)


@dataclass
class PpoAlgorithmSchema:
    """PPO's hyper-parameters: :class:`adaptive_slam.trainers.ppo.PpoConfig` less the run's
    ``seed`` / ``device`` (top level) and ``num_threads`` (trainer); ``d_model`` / ``n_heads``
    interpolate the ``encoder`` group."""

    _target_: str = "adaptive_slam.trainers.ppo.PpoConfig"
    gamma: float = num(ge=0, le=1)
    lmbda: float = num(ge=0, le=1)
    clip_epsilon: float = num(gt=0)
    entropy_coef: float = num(ge=0)
    critic_coef: float = num(ge=0)
    max_grad_norm: float = num(gt=0)
    lr: float = num(gt=0)
    minibatch_size: int = num(ge=1)
    epochs: int = num(ge=1)
    frames_per_batch: int = num(ge=1)
    loss_critic_type: str = MISSING
    normalize_advantage: bool = MISSING
    d_model: int = num(ge=1)
    n_heads: int = num(ge=1)
    bias_loss_coef: float = num(ge=0)


@dataclass
class SacControllerSchema:
    """``controller/sac``, ``controller/eigen_context``: SAC acting on the env's ``context``."""

    name: str = MISSING
    context: Context = MISSING
    algorithm: SacAlgorithmSchema = field(default_factory=SacAlgorithmSchema)


@dataclass
class StaticAlgorithmSchema:
    """The static controller's config: :class:`adaptive_slam.trainers.static.StaticConfig` (no
    hyper-parameters; the run's ``seed`` / ``device`` and the trainer's ``num_threads``)."""

    _target_: str = "adaptive_slam.trainers.static.StaticConfig"


@dataclass
class StaticControllerSchema:
    """``controller/static``: the pipeline keeps its configured parameters."""

    name: str = MISSING
    context: Context = MISSING
    algorithm: StaticAlgorithmSchema = field(default_factory=StaticAlgorithmSchema)


@dataclass
class PpoControllerSchema:
    """``controller/ppo``: PPO's Bernoulli keyframe / loop heads on the shared encoder."""

    name: str = MISSING
    context: Context = MISSING
    algorithm: PpoAlgorithmSchema = field(default_factory=PpoAlgorithmSchema)


# --- encoder/ -----------------------------------------------------------------------------------
@dataclass
class SharedTemporalEncoderSchema:
    """``encoder/shared_temporal``: sizes of :class:`adaptive_slam.modules.SharedTemporalEncoder`
    (its input sizes come from the env's specs)."""

    d_model: int = num(ge=1)
    n_heads: int = num(ge=1)


# --- trainer/ -----------------------------------------------------------------------------------
@dataclass
class OnlineTrainerSchema:
    """``trainer/online``: :func:`adaptive_slam.trainers.builders.run_online`, one action per
    scan for ``total_steps`` scans, or until ``max_episodes`` episodes ended (0: no limit);
    ``keep_checkpoints``: the periodic checkpoints kept beside ``last`` (the newest; null: all)."""

    _target_: str = "adaptive_slam.trainers.builders.run_online"
    _partial_: bool = True
    total_steps: int = num(ge=1)
    max_episodes: int = num(0, ge=0)
    checkpoint_every: int = num(ge=0)
    keep_checkpoints: int | None = num(ge=0)
    resume: str | None = MISSING
    num_threads: int = num(le=1024)  # ≤ 0: torch's default
    progress: bool = MISSING


@dataclass
class PpoTrainerSchema:
    """``trainer/ppo``: :func:`adaptive_slam.trainers.builders.run_ppo`, batches of
    ``frames_per_batch`` frames up to ``total_frames``."""

    _target_: str = "adaptive_slam.trainers.builders.run_ppo"
    _partial_: bool = True
    total_frames: int = num(ge=1)
    resume: str | None = MISSING
    num_threads: int = num(le=1024)  # ≤ 0: torch's default
    progress: bool = MISSING


# --- logger/ ------------------------------------------------------------------------------------
@dataclass
class CsvLoggerSchema:
    """``logger/csv``: :class:`adaptive_slam.trainers.run_logger.RunLogger` in the run dir."""

    _target_: str = "adaptive_slam.trainers.run_logger.RunLogger"
    _partial_: bool = True
    plots: bool = MISSING
    fail_threshold_m: float = num(gt=0)
    flush_every: int = num(ge=1)


# --- the primary config -------------------------------------------------------------------------
@dataclass
class TrainSchema:
    """``config.yaml``: the run's seed and device, and one node per group."""

    seed: int = MISSING
    device: str = MISSING
    env: Any = MISSING
    controller: Any = MISSING
    encoder: Any = MISSING
    trainer: Any = MISSING
    reward: Any = MISSING
    logger: Any = MISSING


#: (group, name, schema) of every node stored by :func:`register_configs`.
SCHEMAS: tuple[tuple[str | None, str, type], ...] = (
    (None, "train_schema", TrainSchema),
    ("env", "slam2d_params_schema", ParamEnvSchema),
    ("env", "slam2d_keyframe_schema", KeyframeEnvSchema),
    ("env", "race_schema", RaceEnvSchema),
    ("reward", "racing_schema", RacingRewardSchema),
    ("reward", "keyframe_schema", KeyframeRewardSchema),
    ("controller", "sac_schema", SacControllerSchema),
    ("controller", "static_schema", StaticControllerSchema),
    ("controller", "ppo_schema", PpoControllerSchema),
    ("encoder", "shared_temporal_schema", SharedTemporalEncoderSchema),
    ("trainer", "online_schema", OnlineTrainerSchema),
    ("trainer", "ppo_schema", PpoTrainerSchema),
    ("logger", "csv_schema", CsvLoggerSchema),
)


def register_configs() -> None:
    """Store every schema of :data:`SCHEMAS` in Hydra's ConfigStore (idempotent); call it before
    composing ``adaptive_slam.conf``'s ``config`` (the app and the tests do)."""
    cs = ConfigStore.instance()
    for group, name, node in SCHEMAS:
        cs.store(group=group, name=name, node=node)


def check_keys(cfg: DictConfig, prefix: str = "") -> None:
    """Raise :class:`ConfigError` naming the first key of ``cfg`` that its node's schema does not
    declare: the compose-time check refuses ``key=value`` for an unknown key, but ``+key=value``
    adds it to a structured node anyway."""
    schema = OmegaConf.get_type(cfg)
    names = (
        {f.name for f in dataclasses.fields(schema)}
        if dataclasses.is_dataclass(schema) and isinstance(schema, type)
        else None
    )
    for key in cfg:
        name = f"{prefix}{key!s}"
        if names is not None and key not in names:
            assert isinstance(schema, type)
            valid = ", ".join(sorted(n for n in names if not n.startswith("_")))
            raise ConfigError(f"unknown config key {name!r}; {schema.__name__} takes {valid}")
        value = cfg._get_node(key)
        if isinstance(value, DictConfig) and not (
            value._is_none() or value._is_missing() or value._is_interpolation()
        ):
            check_keys(value, prefix=f"{name}.")


def check_values(cfg: DictConfig, prefix: str = "") -> None:
    """Raise :class:`ConfigError` naming the first value of ``cfg`` outside its field's domain
    (:func:`num`) or, for any float of a schema node, not finite: ``key=value: must be ...``."""
    schema = OmegaConf.get_type(cfg)
    fields = (
        {f.name: f for f in dataclasses.fields(schema)}
        if dataclasses.is_dataclass(schema) and isinstance(schema, type)
        else {}
    )
    for key in cfg:
        name = f"{prefix}{key!s}"
        node = cfg._get_node(key)
        if isinstance(node, DictConfig):
            if not (node._is_none() or node._is_missing()):
                check_values(node, prefix=f"{name}.")
            continue
        if node is None or node._is_missing() or not fields:
            continue  # a free-form node (env.slam, a scenario) is checked by its own code
        value = cfg[key]
        spec = fields.get(str(key))
        domain = spec.metadata.get("domain") if spec is not None else None
        shown = OmegaConf.to_container(value) if OmegaConf.is_list(value) else value
        items = list(shown) if isinstance(shown, list) else [shown]
        for item in items:
            _check_number(name, shown, item, domain)


def _check_number(name: str, shown: Any, item: Any, domain: dict[str, Any] | None) -> None:
    if isinstance(item, bool) or not isinstance(item, int | float):
        return
    x = float(item)
    if math.isnan(x) or (math.isinf(x) and not (domain or {}).get("inf_ok")):
        raise ConfigError(f"{name}={shown}: must be finite")
    if domain is None:
        return
    for bound, symbol, holds in _BOUNDS:
        limit = domain.get(bound)
        if limit is not None and not holds(x, limit):
            raise ConfigError(f"{name}={shown}: must be {symbol} {limit:g}")
