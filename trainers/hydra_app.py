"""The Hydra application behind ``adaptive-slam train``: compose ``adaptive_slam.conf/config.yaml``
(checked against :mod:`adaptive_slam.trainers.schemas`), run :func:`~.builders.train` into the
job's output dir and print a one-line result. ``-m`` sweeps run one job per combination through
the selected ``hydra/launcher``; ``adaptive-slam summarize DIR`` collects them.

:func:`precheck` composes and checks the command line (every job of a ``-m`` sweep) before Hydra
starts, so that a config error is one line and exit 2 (as for the other commands) with nothing
written; a run that a SIGINT / SIGTERM stopped exits 130 / 143 after its final checkpoint and
``summary.json``.
"""

from __future__ import annotations

import logging
import math
import sys
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import hydra
from hydra.core.hydra_config import HydraConfig
from hydra.errors import HydraException
from hydra.types import RunMode
from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

from adaptive_slam.errors import AdaptiveSlamError

from .builders import train, validate
from .schemas import register_configs
from .signals import exit_code

__all__ = ["format_result", "precheck", "train_main"]

log = logging.getLogger(__name__)

register_configs()


def _train_options(group: str) -> str:
    """``${train_options:GROUP}`` of ``train --help`` (conf/hydra/help/train.yaml): the options
    of ``GROUP``, the one this composition chose in brackets. An app group lists its YAML files
    (not the ConfigStore's schema nodes); ``hydra/...`` lists what Hydra offers (its own options,
    the installed plugins' and conf/hydra/'s files)."""
    from hydra.core.global_hydra import GlobalHydra

    from adaptive_slam.conf_files import group_options

    if group.startswith("hydra/") and GlobalHydra.instance().is_initialized():
        names = sorted(set(GlobalHydra.instance().config_loader().get_group_options(group)))
    else:
        names = group_options(group)
    chosen = HydraConfig.get().runtime.choices.get(group) if HydraConfig.initialized() else None
    items = [f"[{name}]" if name == chosen else name for name in names]
    return ", ".join(items if chosen in names else ["[none]", *items])


OmegaConf.register_new_resolver("train_options", _train_options, replace=True)

# Each file of conf/hydra/launcher/ (ray.yaml when its plugin is installed) replaces the plugin's
# config of the same name. Hydra then also validates it against the plugin's schema and warns
# that this matching by name is deprecated; the files list every key they pass, so they do not
# depend on it, and the warning is only noise in every job's output.
warnings.filterwarnings(
    "ignore", message=r"(?s).*is validated against ConfigStore schema with the same name"
)

#: Summary entries of the one-line result, in order, where present.
RESULT_KEYS = (
    "steps",
    "episodes",
    "failed_episodes",
    "mean_reward",
    "mean_position_error_m",
    "mean_icp_ms",
    "grad_steps",
    "wall_time_s",
)


def _group_choices(choices: Mapping[str, Any]) -> dict[str, str]:
    """The run's own group choices (``env``, ``controller``, ...), without Hydra's groups."""
    return {
        str(k): str(v)
        for k, v in choices.items()
        if v is not None and not str(k).startswith("hydra") and k != "debug_controller"
    }


def format_result(summary: Mapping[str, Any], run_dir: Path) -> str:
    """One line: the group choices and the headline numbers of ``summary``, then ``run_dir``."""
    parts = [f"{k}={summary[k]}" for k in ("env", "controller", "trainer") if k in summary]
    for key in RESULT_KEYS:
        value = summary.get(key)
        if isinstance(value, float):
            parts.append(f"{key}={value:.4g}" if math.isfinite(value) else f"{key}=nan")
        elif value is not None:
            parts.append(f"{key}={value}")
    return f"train: {' '.join(parts)} -> {run_dir}"


@hydra.main(version_base="1.3", config_path="pkg://adaptive_slam.conf", config_name="config")
def train_main(cfg: DictConfig) -> float | None:
    """Run one job of ``adaptive-slam train``; returns its mean reward (for sweepers)."""
    hydra_cfg = HydraConfig.get()
    run_dir = Path(hydra_cfg.runtime.output_dir)
    try:
        summary = train(cfg, run_dir, labels=_group_choices(hydra_cfg.runtime.choices))
    except AdaptiveSlamError as exc:
        if hydra_cfg.mode == RunMode.MULTIRUN:
            raise  # Hydra records the failed job and the sweep goes on to report it
        print(f"adaptive-slam train: error: {exc}", file=sys.stderr)
        sys.exit(2)
    print(format_result(summary, run_dir), flush=True)
    signame = summary.get("signal")
    if summary.get("interrupted") and isinstance(signame, str):
        last = run_dir / "checkpoints" / "last"
        resume = f"; resume with trainer.resume={last}" if last.is_dir() else ""
        print(
            f"adaptive-slam train: stopped by {signame}: summary.json marked interrupted{resume}",
            file=sys.stderr,
        )
        sys.exit(exit_code(signame))
    reward = summary.get("mean_reward")
    return float(reward) if isinstance(reward, int | float) else None


#: Options after which Hydra does something other than run the app (or reads the config
#: elsewhere): :func:`precheck` leaves those command lines to Hydra.
_NOT_A_RUN = {
    "-c",
    "--cfg",
    "-h",
    "--help",
    "--hydra-help",
    "-i",
    "--info",
    "--shell-completion",
    "-sc",
    "-cp",
    "--config-path",
    "-cn",
    "--config-name",
    "-cd",
    "--config-dir",
    "--experimental-rerun",
    "-p",
    "--package",
    "--resolve",
    "--version",
}


#: Lines of Hydra's / OmegaConf's messages that :func:`_one_line` leaves out (the `+key` hint
#: would only lead to check_keys' refusal).
_NOISE = ("object_type=", "reference_type=", "To append to your config use")


def _one_line(exc: BaseException) -> str:
    """Hydra's / OmegaConf's multi-line message (and its cause's) as one line."""
    parts: list[str] = []
    seen: BaseException | None = exc
    while seen is not None and len(parts) < 3:
        for line in str(seen).splitlines():
            line = line.strip().rstrip(".")
            if line and line not in parts and not line.startswith(_NOISE):
                parts.append(line)
        seen = seen.__cause__
    return "; ".join(parts) if parts else type(exc).__name__


_MULTIRUN = ("-m", "--multirun")


def _jobs(argv: list[str]) -> list[list[str]] | None:
    """The overrides of each job of the command line ``argv``: itself for a single run, every
    combination of a ``-m`` sweep of the basic sweeper; ``None`` where Hydra decides (another
    sweeper, ``--cfg``, ``--help``...)."""
    if any(arg.split("=", 1)[0] in _NOT_A_RUN for arg in argv):
        return None
    overrides = [arg for arg in argv if arg not in _MULTIRUN]
    if len(overrides) == len(argv):
        return [overrides]
    if any(arg.lstrip("~+").startswith(("hydra/sweeper", "hydra.sweeper")) for arg in overrides):
        return None
    from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
    from hydra.core.override_parser.overrides_parser import OverridesParser

    parsed = OverridesParser.create().parse_overrides(overrides)
    return [list(job) for batch in BasicSweeper.split_arguments(parsed, None) for job in batch]


def precheck(argv: list[str]) -> str | None:
    """Compose ``config.yaml`` with the overrides of each job of ``argv`` (one, or each
    combination of a ``-m`` sweep) and :func:`~.builders.validate` it: the first error as one line
    (for a sweep, with the job's overrides), ``None`` when all are fine. Command lines Hydra
    answers itself (``--cfg``, ``--help``...) or another sweeper's are not checked here."""
    from hydra import compose, initialize_config_module

    sweep = any(arg in _MULTIRUN for arg in argv)
    job: list[str] = []
    try:
        jobs = _jobs(argv)
        if jobs is None:
            return None
        with initialize_config_module("adaptive_slam.conf", version_base="1.3"):
            for job in jobs:
                validate(compose("config", overrides=job))
    except AdaptiveSlamError as exc:
        message = str(exc)
    except (HydraException, OmegaConfBaseException) as exc:
        message = _one_line(exc)
    else:
        return None
    return f"{message} (sweep job {' '.join(job)})" if sweep and job else message


if __name__ == "__main__":
    train_main()
