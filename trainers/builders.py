"""Build one training run from the composed ``adaptive-slam train`` config.

Each builder takes the sub-config it needs (``make_env(cfg.env)``, ``make_logger(cfg.logger,
run_dir)``, ...) and instantiates its ``_target_`` with :func:`hydra.utils.instantiate`; nodes
whose sizes or objects only exist at run time are ``_partial_`` and get them here (the trainer
reads the network sizes from the env's specs). :func:`train` is the one function that takes the
whole config: it wires env → logger → trainer and runs them. The two loops the ``trainer`` group
selects are :func:`run_online` and :func:`run_ppo`.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

from hydra.errors import InstantiationException
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf

from adaptive_slam.config_build import NON_NEGATIVE, Domain, at_least, domains
from adaptive_slam.errors import AdaptiveSlamError, ConfigError, InputFormatError

from .checkpoint import read_checkpoint
from .run_logger import RunLogger, progress

if TYPE_CHECKING:
    from torchrl.envs import EnvBase

__all__ = [
    "make_algorithm",
    "make_env",
    "make_logger",
    "make_trainer",
    "run_online",
    "run_ppo",
    "train",
    "validate",
]

#: A built run: call it to run the loop; returns the run's summary.
Run = Callable[[], dict[str, Any]]


def _instantiate(node: DictConfig, **kwargs: Any) -> Any:
    # Resolve interpolations against the whole tree and turn the schema's enums back into the
    # strings the library code expects, then hand plain containers to the _target_.
    container = OmegaConf.to_container(node, resolve=True, enum_to_str=True)
    try:
        return instantiate(container, _convert_="all", **kwargs)
    except InstantiationException as exc:
        # the project's own errors already name the key or value: pass them on unwrapped
        if isinstance(exc.__cause__, AdaptiveSlamError):
            raise exc.__cause__ from None
        raise


def make_env(env_cfg: DictConfig) -> EnvBase:
    """The environment of ``cfg.env`` (its reward and context are interpolated into it)."""
    return _instantiate(env_cfg)


def make_logger(logger_cfg: DictConfig, run_dir: Path) -> RunLogger:
    """The run logger of ``cfg.logger``, writing into ``run_dir``."""
    return _instantiate(logger_cfg)(run_dir=Path(run_dir))


def make_algorithm(controller_cfg: DictConfig, *, seed: int, device: str) -> Any:
    """The controller's config dataclass (``StaticConfig``, ``SacConfig``, ``PpoConfig``) with
    the run's ``seed`` and ``device``."""
    return _instantiate(controller_cfg.algorithm, seed=seed, device=device)


def make_trainer(
    trainer_cfg: DictConfig,
    controller_cfg: DictConfig,
    env: EnvBase,
    logger: RunLogger,
    run_dir: Path,
    *,
    seed: int,
    device: str,
) -> Run:
    """The loop of ``cfg.trainer`` (:func:`run_online` or :func:`run_ppo`, with its length and
    checkpointing) bound to the env, the controller's algorithm, the logger and the run dir."""
    loop = _instantiate(trainer_cfg)
    algorithm = make_algorithm(controller_cfg, seed=seed, device=device)
    return functools.partial(loop, env, algorithm, logger, Path(run_dir))


@contextlib.contextmanager
def _progress_bar(
    total: int, enabled: bool, description: str
) -> Iterator[Callable[[int], None] | None]:
    """An ``on_step(count)`` callback that moves a progress bar to ``count``, or ``None`` when
    disabled or stderr is not a terminal."""
    bar = progress(total, description) if enabled else None
    if bar is None:
        yield None
        return
    task = bar.tasks[0].id
    with bar:
        yield lambda count: bar.update(task, completed=count)


#: ``trainer.num_threads``: ≤ 0 leaves torch's default.
THREADS = Domain(high=1024)


@domains(
    total_steps=at_least(1),
    checkpoint_every=NON_NEGATIVE,
    num_threads=THREADS,
    max_episodes=NON_NEGATIVE,
    keep_checkpoints=NON_NEGATIVE,
)
def run_online(
    env: EnvBase,
    algorithm: Any,
    logger: RunLogger,
    run_dir: Path,
    *,
    total_steps: int,
    checkpoint_every: int,
    resume: str | None,
    num_threads: int,
    progress: bool = True,
    max_episodes: int = 0,
    keep_checkpoints: int | None = None,
) -> dict[str, Any]:
    """``trainer=online``: one action per scan for ``total_steps`` scans, or until
    ``max_episodes`` episodes ended (0: no limit; the paper's protocol counts laps). With a
    ``SacConfig`` (controller=sac, sac_encoder, eigen_context),
    :class:`~adaptive_slam.trainers.sac_online.OnlineSacTrainer` learns while it acts,
    checkpointing into ``run_dir/checkpoints`` every ``checkpoint_every`` scans and at the end,
    or resuming from the checkpoint directory ``resume``, keeping the ``keep_checkpoints`` newest
    periodic ones beside ``last``; with a ``StaticConfig`` (controller=static) the pipeline
    keeps its parameters. Returns the run's summary."""
    from .sac_online import OnlineSacTrainer, SacConfig
    from .static import StaticConfig, StaticController, run_controller

    if isinstance(algorithm, StaticConfig):
        if resume is not None:
            raise ConfigError("trainer.resume: the static controller has no checkpoint to resume")

        with _progress_bar(total_steps, progress, "scans") as on_step:
            return run_controller(
                env,
                StaticController(env),
                total_steps,
                logger,
                on_step=on_step,
                summary_extra={"algorithm": "static"},
                max_episodes=max_episodes,
            )
    if not isinstance(algorithm, SacConfig):
        raise ConfigError(
            f"trainer=online runs controller=sac, sac_encoder, eigen_context or static, not a "
            f"{type(algorithm).__name__}: use trainer=ppo (controller=ppo selects it)"
        )
    config = dataclasses.replace(
        algorithm, checkpoint_every=checkpoint_every, num_threads=num_threads
    )
    checkpoint_dir = Path(run_dir) / "checkpoints"
    if resume is not None:
        _check_resume_target(Path(resume), "trainer.total_steps", total_steps)
        trainer = OnlineSacTrainer.load(
            Path(resume), env, config, logger, checkpoint_dir, keep_checkpoints
        )
    else:
        trainer = OnlineSacTrainer(env, config, logger, checkpoint_dir, keep_checkpoints)
    with _progress_bar(total_steps, progress, "scans") as on_step:
        return trainer.run(total_steps, on_step=on_step, max_episodes=max_episodes)


@domains(total_frames=at_least(1), num_threads=THREADS)
def run_ppo(
    env: EnvBase,
    algorithm: Any,
    logger: RunLogger,
    run_dir: Path,
    *,
    total_frames: int,
    resume: str | None,
    num_threads: int,
    progress: bool = True,
) -> dict[str, Any]:
    """``trainer=ppo``: :class:`~adaptive_slam.trainers.ppo.PpoTrainer` collects batches of
    ``frames_per_batch`` frames and updates on them until ``total_frames`` (a global count: a run
    resumed from the checkpoint directory ``resume`` continues up to it); the final checkpoint
    goes to ``run_dir/checkpoints/last``. Returns the run's summary."""
    from .ppo import PpoConfig, PpoTrainer

    if not isinstance(algorithm, PpoConfig):
        raise ConfigError(
            f"trainer=ppo runs controller=ppo, not a {type(algorithm).__name__}: use trainer=online"
        )
    config = dataclasses.replace(algorithm, num_threads=num_threads)
    checkpoint_dir = Path(run_dir) / "checkpoints"
    if resume is not None:
        _check_resume_target(Path(resume), "trainer.total_frames", total_frames)
        trainer = PpoTrainer.load(Path(resume), env, config, logger, checkpoint_dir)
    else:
        trainer = PpoTrainer(env, config, logger, checkpoint_dir)
    with _progress_bar(total_frames, progress, "frames") as on_batch:
        return trainer.run(total_frames, on_batch=on_batch)


#: The checkpoint counter each trainer's length is compared with, by algorithm.
_COUNTERS = {"sac_online": "total_steps", "ppo": "frames"}


def _check_resume_target(resume: Path, key: str, target: int) -> dict[str, Any]:
    """The checkpoint at ``resume`` (:func:`read_checkpoint`), refused with a :class:`ConfigError`
    naming ``key`` when ``target`` does not go beyond the step it was written at."""
    state = read_checkpoint(resume)
    algorithm = state.get("spec", {}).get("algorithm")
    counter = _COUNTERS.get(str(algorithm))
    if counter is not None:
        done = int(state.get("counters", {}).get(counter, 0))
        if target <= done:
            raise ConfigError(
                f"{key}={target}: the checkpoint {resume} is at {counter} {done}; "
                f"resume to a {key} above it"
            )
    return state


def set_threads(num_threads: int) -> None:
    """``trainer.num_threads`` at a run's start: ``torch.set_num_threads`` (process-wide), for
    every controller, static included; ``<= 0`` leaves torch's default (one thread per core).
    One thread (the shipped trainer configs) keeps runs reproducible and the per-decision
    latency low while other processes share the cores (README, the shared encoder)."""
    if num_threads > 0:
        import torch

        torch.set_num_threads(num_threads)


def validate(cfg: DictConfig) -> None:
    """Every check of a composed ``train`` config that needs no env: the keys
    (:func:`check_keys`), the values' domains (:func:`check_values`), the controller × env ×
    trainer pair (:func:`~.controllers.check_pair`: refused naming what is missing and what
    fits) and, with ``trainer.resume``, the checkpoint (readable, this format, of this
    controller's algorithm, before the run's length). Raises the project's errors, naming the
    key or path."""
    from .controllers import check_env, check_pair
    from .schemas import check_keys, check_values  # schemas are made from this module's loops
    from .static import StaticConfig

    check_keys(cfg)
    check_values(cfg)
    env_node = OmegaConf.to_container(cfg.env, resolve=True, enum_to_str=True)
    check_env(str(cfg.env.get("_target_", "")), env_node)
    algorithm = make_algorithm(cfg.controller, seed=int(cfg.seed), device=str(cfg.device))
    check_pair(
        str(cfg.controller.name),
        algorithm,
        str(cfg.env.get("_target_", "")),
        str(cfg.trainer.get("_target_", "")),
    )
    resume = cfg.trainer.get("resume")
    if resume is None:
        return
    if isinstance(algorithm, StaticConfig):
        raise ConfigError("trainer.resume: the static controller has no checkpoint to resume")
    key = "total_steps" if "total_steps" in cfg.trainer else "total_frames"
    state = _check_resume_target(Path(str(resume)), f"trainer.{key}", int(cfg.trainer[key]))
    want = "sac_online" if key == "total_steps" else "ppo"
    have = state.get("spec", {}).get("algorithm")
    if have != want:
        raise InputFormatError(
            Path(str(resume)),
            None,
            f"checkpoint of algorithm={have!r}, this run (controller={cfg.controller.name}) "
            f"has algorithm={want!r}",
        )
    # the network sizes the config fixes (the env's sizes are checked when the trainer loads)
    spec = state.get("spec", {})
    algo = cfg.controller.algorithm
    sizes = ("hidden",) if want == "sac_online" else ("d_model", "n_heads")
    for name in sizes:
        value = OmegaConf.to_container(algo[name]) if name == "hidden" else int(algo[name])
        if name in spec and spec[name] != value:
            raise InputFormatError(
                Path(str(resume)),
                None,
                f"checkpoint of networks with {name}={spec[name]}, this run has "
                f"controller.algorithm.{name}={value}",
            )


def train(
    cfg: DictConfig, run_dir: Path, labels: Mapping[str, Any] | None = None
) -> dict[str, Any]:
    """One run of the composed config ``cfg``, everything written into ``run_dir``: builds the env,
    the logger and the trainer, runs it and returns the summary (also in ``summary.json``), with
    ``labels`` (e.g. the group choices) added to it. The config is checked first
    (:func:`validate`), before the env is built."""
    validate(cfg)
    set_threads(int(cfg.trainer.num_threads))  # before the env: its build runs torch too
    run_dir = Path(run_dir)
    env = make_env(cfg.env)
    try:
        logger = make_logger(cfg.logger, run_dir)
        run = make_trainer(
            cfg.trainer,
            cfg.controller,
            env,
            logger,
            run_dir,
            seed=int(cfg.seed),
            device=str(cfg.device),
        )
        result = run()
    finally:
        env.close()
    extra = {**dict(labels or {}), "controller": str(cfg.controller.name), "seed": int(cfg.seed)}
    return logger.close({**result, **extra})
