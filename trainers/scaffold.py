"""The scaffold both learning trainers share (:class:`~.sac_online.OnlineSacTrainer`,
:class:`~.ppo.PpoTrainer`): the run's torch threads, seed and device, the checkpoint directory
(save: flush the logger, write ``state.pt`` and ``meta.json`` atomically; load: read and check the
checkpoint, restore the trainer, rebuild the env's episode, continue the logger, restore the RNG
states last) and the run loop's signal handling and summary.

A trainer supplies what is its own: ``spec``, ``state_dict`` and ``_restore`` (what a checkpoint
holds), ``_resume_env`` (how the env's current episode is rebuilt), ``_meta`` (the ``meta.json``
counters) and ``_run`` (the loop). Hand-written because TorchRL's ``Trainer``
class has no online-while-deploying loop, no episode replay on resume and no atomic checkpoint
directories; it is a small base class, not a framework.
"""

from __future__ import annotations

import abc
import contextlib
import logging
from pathlib import Path
from typing import Any, ClassVar, TypeVar

import torch

from adaptive_slam.atomic import write_json
from adaptive_slam.errors import InputFormatError

from .checkpoint import (
    FORMAT_VERSION,
    atomic_dir,
    check_checkpoint,
    read_checkpoint,
    restore_rng_state,
    save_state,
)
from .run_logger import RunLogger
from .signals import StopOnSignal

__all__ = ["TrainerScaffold", "setup_torch"]

log = logging.getLogger(__name__)

T = TypeVar("T", bound="TrainerScaffold")


def setup_torch(num_threads: int, seed: int, device: str) -> torch.device:
    """``torch.set_num_threads(num_threads)`` (process-wide; ≤ 0 leaves torch's default), seed
    torch's global RNG with ``seed`` and return ``device`` as a ``torch.device``."""
    if num_threads > 0:
        torch.set_num_threads(num_threads)
    torch.manual_seed(seed)
    return torch.device(device)


class TrainerScaffold(abc.ABC):
    """Base of the learning trainers: see the module docstring. ``algorithm`` names the trainer
    in checkpoints and summaries; ``counter`` the attribute a run's length counts (the
    ``meta.json`` entry of the same name and the logger's resume step)."""

    algorithm: ClassVar[str]
    counter: ClassVar[str]

    logger: RunLogger | None
    checkpoint_dir: Path | None
    device: torch.device
    episode_steps: int
    interrupted: str | None

    def _setup(
        self,
        config: Any,
        logger: RunLogger | None,
        checkpoint_dir: Path | None,
    ) -> None:
        """The shared part of ``__init__``: logger, checkpoint dir, threads, seed, device."""
        self.logger = logger
        self.checkpoint_dir = None if checkpoint_dir is None else Path(checkpoint_dir)
        self.device = setup_torch(int(config.num_threads), int(config.seed), str(config.device))
        self.interrupted = None

    # --- what a trainer supplies ------------------------------------------------------------------
    @abc.abstractmethod
    def spec(self) -> dict[str, Any]:
        """What a checkpoint must share with the trainer that loads it."""

    @abc.abstractmethod
    def state_dict(self) -> dict[str, Any]:
        """Everything ``state.pt`` holds (with ``"format"``, ``"spec"`` and ``"rng"``)."""

    @abc.abstractmethod
    def _restore(self, path: Path, state: dict[str, Any]) -> None:
        """Restore networks, optimisers and counters from ``state`` (``KeyError`` /
        ``RuntimeError`` / ``ValueError`` / ``TypeError`` mean it does not fit)."""

    @abc.abstractmethod
    def _resume_env(self, path: Path, state: dict[str, Any]) -> None:
        """Rebuild the env's current episode (and whatever else lives beside ``state.pt``)."""

    @abc.abstractmethod
    def _meta(self) -> dict[str, Any]:
        """The counters of ``meta.json`` beside ``algorithm`` and ``format``."""

    def _write_extra(self, directory: Path) -> dict[str, Any]:
        """Write files beside ``state.pt`` (a replay buffer); returns ``meta.json`` entries."""
        del directory
        return {}

    @abc.abstractmethod
    def _run(self, stopper: StopOnSignal, *args: Any, **kwargs: Any) -> dict[str, Any]:
        """The loop, stopping when ``stopper.stopped``; returns the run's own summary."""

    # --- the shared parts -------------------------------------------------------------------------
    def run_loop(self, *args: Any, **kwargs: Any) -> dict[str, Any]:
        """:meth:`_run` under :class:`StopOnSignal`: a SIGINT / SIGTERM ends the loop as if its
        length were reached (:attr:`interrupted`, the summary's ``"interrupted"`` and
        ``"signal"``); the logger is closed with the summary, which is returned."""
        self.interrupted = None
        with StopOnSignal() as stopper:
            summary = self._run(stopper, *args, **kwargs)
            self.interrupted = stopper.name
        summary["interrupted"] = self.interrupted is not None
        if self.interrupted is not None:
            summary["signal"] = self.interrupted
        if self.logger is not None:
            summary = self.logger.close(summary)
        return summary

    def save_checkpoint(self, path: Path) -> Path:
        """Write ``state.pt`` (:meth:`state_dict`), the trainer's extra files and ``meta.json``
        into ``path`` atomically (a temp dir, then a rename), after flushing the logger's CSVs
        so that they hold every row up to the checkpoint."""
        path = Path(path)
        if self.logger is not None:
            self.logger.flush()
        with self._checkpoint_lock(), atomic_dir(path) as tmp:
            save_state(tmp, self.state_dict())
            extra = self._write_extra(tmp)
            meta = {"algorithm": self.algorithm, "format": FORMAT_VERSION, **self._meta(), **extra}
            write_json(tmp / "meta.json", meta)
        log.info("checkpoint %s (%s %d)", path, self.counter, getattr(self, self.counter))
        return path

    env: Any

    def _env_state(self) -> dict[str, Any]:
        """The env's controlled parameter values where it exposes them (ParamAdaptEnv: the
        fractional values it accumulates, and the pipeline's applied ones): what a resumed
        trainer restores before it replays the current episode, since they carry over episodes."""
        base = getattr(self.env, "base_env", self.env)
        out: dict[str, Any] = {}
        theta = getattr(base, "_theta", None)
        if isinstance(theta, dict):
            out["theta"] = dict(theta)
        pipeline = getattr(base, "pipeline", None)
        if pipeline is not None and hasattr(pipeline, "params"):
            out["pipeline_params"] = {k: float(v) for k, v in dict(pipeline.params).items()}
        return out

    def _restore_env_state(self, state: dict[str, Any]) -> None:
        """Set the env's carried parameter values of :meth:`_env_state` (ParamAdaptEnv applies
        them to the fresh pipeline at its next reset; the trainer resets before its next step)."""
        base = getattr(self.env, "base_env", self.env)
        theta = getattr(base, "_theta", None)
        if isinstance(theta, dict) and "theta" in state:
            theta.update({k: float(v) for k, v in state["theta"].items() if k in theta})

    def _checkpoint_lock(self) -> Any:
        """A context held while a checkpoint is written (the thread learner's lock)."""
        return contextlib.nullcontext()

    @classmethod
    def _from_checkpoint(
        cls: type[T], path: Path, state: dict[str, Any], trainer: T, logger: RunLogger | None
    ) -> T:
        """Check ``state`` against ``trainer``, restore it, rebuild the env's episode, continue
        a ``logger`` writing into the checkpoint's own run dir, restore the RNG states last."""
        check_checkpoint(path, state, trainer.spec())
        try:
            trainer._restore(Path(path), state)
        except (KeyError, RuntimeError, ValueError, TypeError) as exc:
            reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            raise InputFormatError(
                Path(path) / "state.pt", None, f"checkpoint does not fit this trainer ({reason})"
            ) from None
        trainer._resume_env(Path(path), state)
        if logger is not None and Path(path).resolve().parent.parent == logger.run_dir.resolve():
            step = int(getattr(trainer, cls.counter))
            logger.resume(step, trainer.episode_steps, state.get("logger"))
        restore_rng_state(state["rng"])
        return trainer

    @staticmethod
    def _read(path: Path) -> dict[str, Any]:
        """The checkpoint at ``path`` (:func:`read_checkpoint`: InputFormatError naming it)."""
        return read_checkpoint(path)
