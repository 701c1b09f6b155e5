"""Dataclass schemas of the ``adaptive-slam train`` config tree, stored in Hydra's ConfigStore.

Where an option builds a library dataclass (the rewards' ``RewardConfig`` /
``KeyframeRewardConfig``, the controllers' ``SacConfig`` / ``PpoConfig`` / ``StaticConfig``), the
schema is made from that dataclass (:func:`schema_of`): the same fields, types, defaults and
numeric domains (``config_build.domains``), so every setting has one source and the YAML states
only what differs from it. The env, trainer and logger nodes build functions, whose schemas are
written here.

Every option of a group starts its defaults list with its schema (``controller/sac.yaml`` →
``/controller/sac_schema@controller``), so OmegaConf checks each key and type while Hydra merges
the files and the command line: a misspelt key (``controller.algorithm.batchsize=8``) or a wrong
type (``trainer.total_steps=many``) stops ``adaptive-slam train`` before any work, with a message
naming the full key. In the hand-written schemas (env, trainer, logger), fields are
:data:`~omegaconf.MISSING` where the YAML must give the value. :func:`check_keys` catches what the
merge lets through (keys added with ``+key=value``).

Choices are enums, so that a wrong choice is refused at compose time too. Network sizes are not
here: the trainers read them from the env's specs at build time (``_partial_: true`` nodes).

Numeric fields carry their domain (:func:`num`: ``ge`` / ``gt`` / ``le`` / ``lt`` bounds, finite
unless ``inf_ok``; a list field's bounds hold for each item) and every float of a node must be
finite; :func:`check_values` refuses a value outside it naming the dotted key
(``trainer.total_steps=-5: must be >= 1``).
"""

from __future__ import annotations

import collections.abc
import copy
import dataclasses
import functools
import inspect
import math
import operator
import types
import typing
from dataclasses import dataclass, field
from enum import Enum
from typing import Any, get_args, get_origin

from hydra.core.config_store import ConfigStore
from omegaconf import MISSING, DictConfig, OmegaConf

from adaptive_slam.config_build import Domain, field_domains
from adaptive_slam.envs.factories import make_slam2d_keyframe_env, make_slam2d_param_env
from adaptive_slam.envs.keyframe_gate import KeyframeRewardConfig
from adaptive_slam.envs.lio_gate import make_lio_gate_env
from adaptive_slam.envs.param_adapt import Context, PoseObs
from adaptive_slam.envs.race import make_race_env
from adaptive_slam.envs.reward import RewardConfig
from adaptive_slam.errors import ConfigError

from .builders import run_online, run_ppo
from .ppo import PpoConfig
from .run_logger import RunLogger
from .sac_online import SacConfig
from .static import StaticConfig

__all__ = [
    "Context",
    "CsvLoggerSchema",
    "KeyframeEnvSchema",
    "KeyframeRewardSchema",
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
    "TrainSchema",
    "check_keys",
    "check_values",
    "num",
    "register_configs",
    "schema_of",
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


#: Types a schema field keeps as they are (OmegaConf checks them); anything else becomes ``Any``.
_PRIMITIVES = (int, float, bool, str)


def _schema_type(hint: Any) -> Any:
    """An OmegaConf-compatible type for a library field's or argument's type hint: a choice
    set's Enum for ``Enum | str``, ``list`` for a tuple or sequence, ``dict`` for a mapping,
    ``Optional`` kept, and ``Any`` for what OmegaConf cannot type (another union, an object
    given by interpolation such as a reward config)."""
    origin = get_origin(hint)
    if origin is typing.Union or origin is types.UnionType:
        args = [a for a in get_args(hint) if a is not type(None)]
        optional = len(args) < len(get_args(hint))
        enums = [a for a in args if isinstance(a, type) and issubclass(a, Enum)]
        inner = _schema_type(args[0]) if len(args) == 1 else (enums[0] if enums else Any)
        return typing.Optional[inner] if optional and inner is not Any else inner  # noqa: UP045
    if origin in (tuple, list, collections.abc.Sequence):
        item = _schema_type(get_args(hint)[0]) if get_args(hint) else Any
        return list[item]  # type: ignore[valid-type]
    if origin in (dict, collections.abc.Mapping):
        return dict[str, Any]
    if origin is typing.Literal:
        return str
    if hint in _PRIMITIVES or (isinstance(hint, type) and issubclass(hint, Enum)):
        return hint
    return Any


def _argument_hints(function: Any) -> dict[str, Any]:
    """The evaluated type hints of ``function``'s arguments; an annotation naming a type that
    is only imported for type checking (the trainer loops' ``EnvBase``) becomes ``Any``."""
    try:
        return typing.get_type_hints(function)
    except NameError:
        pass
    hints: dict[str, Any] = {}
    for name, annotation in getattr(function, "__annotations__", {}).items():
        try:
            hints[name] = (
                eval(annotation, function.__globals__)
                if isinstance(annotation, str)
                else annotation
            )  # noqa: S307
        except NameError:
            hints[name] = Any
    return hints


def _defaults(target: Any, exclude: tuple[str, ...]) -> list[tuple[str, Any, Any]]:
    """``(name, type hint, default)`` of the fields of dataclass ``target`` or the arguments of
    the function / class ``target`` (``MISSING`` where there is no default)."""
    if dataclasses.is_dataclass(target) and isinstance(target, type):
        hints = typing.get_type_hints(target)
        out = []
        for f in dataclasses.fields(target):
            if f.default is not dataclasses.MISSING:
                default = f.default
            elif f.default_factory is not dataclasses.MISSING:
                default = f.default_factory()
            else:
                default = MISSING
            out.append((f.name, hints[f.name], default))
    else:
        function = target.__init__ if isinstance(target, type) else target  # type: ignore[misc]
        hints = _argument_hints(function)
        out = [
            (name, hints.get(name, Any), MISSING if p.default is p.empty else p.default)
            for name, p in inspect.signature(function).parameters.items()
            if name != "self" and p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD)
        ]
    return [item for item in out if item[0] not in exclude]


def schema_of(target: Any, name: str, exclude: tuple[str, ...] = (), partial: bool = False) -> type:
    """The Hydra schema of ``target`` — a library dataclass, a factory function or a class —
    made from it: ``_target_`` (and ``_partial_`` when its node is completed at build time) and
    every field / argument but ``exclude`` (given at build time) with its type
    (:func:`_schema_type`), default and declared domain (``config_build.domains``), so that the
    YAML, the schema and the code cannot disagree about a setting."""
    declared = field_domains(target)
    path = _installed_path(target)
    specs: list[tuple[str, Any, Any]] = [("_target_", str, field(default=path))]
    if partial:
        specs.append(("_partial_", bool, field(default=True)))
    for key, hint, default in _defaults(target, exclude):
        if isinstance(default, tuple):
            default = list(default)
        # the declared domain in num()'s form, read by check_values
        meta = {"domain": _bounds(declared[key])} if key in declared else {}
        if isinstance(default, list | dict):
            spec = field(default_factory=functools.partial(copy.copy, default), metadata=meta)
        else:
            spec = field(default=default, metadata=meta)
        specs.append((key, _schema_type(hint), spec))
    schema = dataclasses.make_dataclass(name, specs)
    schema.__doc__ = f"Made from :func:`{path}` (:func:`schema_of`)."
    return schema


def _installed_path(target: Any) -> str:
    """``target``'s dotted path under the installed ``adaptive_slam`` root: ``trainers`` and
    ``modules`` sit at the repository root and import as ``adaptive_slam.trainers`` /
    ``adaptive_slam.modules``; imported by their bare names (from a checkout), they would be a
    second copy whose classes differ, so a ``_target_`` always names the installed one."""
    module = str(target.__module__)
    if module.split(".", 1)[0] in ("trainers", "modules"):
        module = f"adaptive_slam.{module}"
    return f"{module}.{target.__qualname__}"


def _bounds(domain: Domain) -> dict[str, Any]:
    """A :class:`~adaptive_slam.config_build.Domain` as :func:`num`'s bounds."""
    bounds: dict[str, Any] = {"ge": None, "gt": None, "le": None, "lt": None, "inf_ok": False}
    bounds["gt" if domain.low_open else "ge"] = domain.low
    bounds["lt" if domain.high_open else "le"] = domain.high
    return bounds


_BOUNDS = (
    ("ge", ">=", operator.ge),
    ("gt", ">", operator.gt),
    ("le", "<=", operator.le),
    ("lt", "<", operator.lt),
)


# --- env/ ---------------------------------------------------------------------------------------
#: ``env/slam2d_params``: made from :func:`adaptive_slam.envs.factories.make_slam2d_param_env`.
ParamEnvSchema = schema_of(make_slam2d_param_env, "ParamEnvSchema")
#: ``env/slam2d_keyframe``: made from :func:`adaptive_slam.envs.factories.make_slam2d_keyframe_env`.
KeyframeEnvSchema = schema_of(make_slam2d_keyframe_env, "KeyframeEnvSchema")
#: ``env/lio_gate``: made from :func:`adaptive_slam.envs.lio_gate.make_lio_gate_env`.
LioGateEnvSchema = schema_of(make_lio_gate_env, "LioGateEnvSchema")


#: ``env/race``: made from :func:`adaptive_slam.envs.race.make_race_env` (``frontend`` is the
#: ``env/frontend`` group's node, checked by ``FrontEndConfig`` before any work).
RaceEnvSchema = schema_of(make_race_env, "RaceEnvSchema")


# --- reward/ ------------------------------------------------------------------------------------
#: ``reward/racing``, ``reward/slam2d``: made from :class:`~adaptive_slam.envs.reward.RewardConfig`.
RacingRewardSchema = schema_of(RewardConfig, "RacingRewardSchema")
#: ``reward/keyframe``: made from :class:`~adaptive_slam.envs.keyframe_gate.KeyframeRewardConfig`.
KeyframeRewardSchema = schema_of(KeyframeRewardConfig, "KeyframeRewardSchema")


# --- controller/ --------------------------------------------------------------------------------
#: SAC's hyper-parameters, made from :class:`~adaptive_slam.trainers.sac_online.SacConfig`, less the
#: run's ``seed`` / ``device`` (top level) and ``checkpoint_every`` / ``num_threads`` (trainer).
SacAlgorithmSchema = schema_of(
    SacConfig, "SacAlgorithmSchema", exclude=("seed", "device", "checkpoint_every", "num_threads")
)
#: PPO's hyper-parameters, made from :class:`~adaptive_slam.trainers.ppo.PpoConfig`, less the run's
#: ``seed`` / ``device`` and the trainer's ``num_threads``; ``controller/ppo.yaml`` interpolates
#: ``d_model`` / ``n_heads`` from the ``encoder`` group.
PpoAlgorithmSchema = schema_of(
    PpoConfig, "PpoAlgorithmSchema", exclude=("seed", "device", "num_threads")
)
#: The static controller's config, made from :class:`~adaptive_slam.trainers.static.StaticConfig`
#: (no hyper-parameters: the run's ``seed`` / ``device`` and the trainer's ``num_threads``).
StaticAlgorithmSchema = schema_of(
    StaticConfig, "StaticAlgorithmSchema", exclude=("seed", "device", "num_threads")
)


@dataclass
class SacControllerSchema:
    """``controller/sac``, ``controller/eigen_context``: SAC acting on the env's ``context``."""

    name: str = MISSING
    context: Context = MISSING
    algorithm: Any = field(default_factory=SacAlgorithmSchema)


@dataclass
class StaticControllerSchema:
    """``controller/static``: the pipeline keeps its configured parameters."""

    name: str = MISSING
    context: Context = MISSING
    algorithm: Any = field(default_factory=StaticAlgorithmSchema)


@dataclass
class PpoControllerSchema:
    """``controller/ppo``: PPO's Bernoulli keyframe / loop heads on the shared encoder."""

    name: str = MISSING
    context: Context = MISSING
    algorithm: Any = field(default_factory=PpoAlgorithmSchema)


# --- encoder/ -----------------------------------------------------------------------------------
@dataclass
class SharedTemporalEncoderSchema:
    """``encoder/shared_temporal``: sizes of :class:`adaptive_slam.modules.SharedTemporalEncoder`
    (its input sizes come from the env's specs)."""

    d_model: int = num(ge=1)
    n_heads: int = num(ge=1)


#: The arguments of a trainer loop given at build time.
_BUILT = ("env", "algorithm", "logger", "run_dir")


# --- trainer/ -----------------------------------------------------------------------------------
#: ``trainer/online``: made from :func:`adaptive_slam.trainers.builders.run_online` (the env, the
#: controller's config, the logger and the run dir are given at build time).
OnlineTrainerSchema = schema_of(run_online, "OnlineTrainerSchema", _BUILT, partial=True)
#: ``trainer/ppo``: made from :func:`adaptive_slam.trainers.builders.run_ppo`.
PpoTrainerSchema = schema_of(run_ppo, "PpoTrainerSchema", _BUILT, partial=True)


# --- logger/ ------------------------------------------------------------------------------------
#: ``logger/csv``: made from :class:`adaptive_slam.trainers.run_logger.RunLogger` (the run dir is
#: given at build time).
CsvLoggerSchema = schema_of(RunLogger, "CsvLoggerSchema", ("run_dir",), partial=True)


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
    ("env", "lio_gate_schema", LioGateEnvSchema),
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
