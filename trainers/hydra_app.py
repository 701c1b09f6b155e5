"""The Hydra application behind ``adaptive-slam train``: compose ``adaptive_slam.conf/config.yaml``
(checked against :mod:`adaptive_slam.trainers.schemas`), run :func:`~.builders.train` into the
job's output dir and print a one-line result. ``-m`` sweeps run one job per combination through
the selected ``hydra/launcher``; ``adaptive-slam summarize DIR`` collects them.

:func:`precheck` composes and checks a single run's command line before Hydra starts it, so that
a config error is one line and exit 2 (as for the other commands) with nothing written; a run that
a SIGINT / SIGTERM stopped exits 130 / 143 after its final checkpoint and ``summary.json``.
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
from omegaconf import DictConfig
from omegaconf.errors import OmegaConfBaseException

from adaptive_slam.errors import AdaptiveSlamError

from .builders import train, validate
from .schemas import register_configs
from .signals import exit_code

__all__ = ["format_result", "precheck", "train_main"]

log = logging.getLogger(__name__)

register_configs()

# conf/hydra/launcher/joblib.yaml (and submitit_slurm.yaml, ray.yaml when their plugins are
# installed) replaces the plugin's config of the same name. Hydra then also validates it against
# the plugin's schema and warns that this matching by name is deprecated; the files list every key
# they pass, so they do not depend on it, and the warning is only noise in every job's output.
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


#: Options after which Hydra does something other than one run of the app (or reads the config
#: elsewhere): :func:`precheck` leaves those command lines to Hydra.
_NOT_A_RUN = {
    "-m",
    "--multirun",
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


def precheck(argv: list[str]) -> str | None:
    """Compose ``config.yaml`` with the overrides ``argv`` and :func:`~.builders.validate` it; the
    error as one line (``None``: fine). Command lines that are not a single run (``-m``, ``--cfg``,
    ``--help``...) are not checked here (``None``): Hydra handles them."""
    if any(arg.split("=", 1)[0] in _NOT_A_RUN for arg in argv):
        return None
    from hydra import compose, initialize_config_module

    try:
        with initialize_config_module("adaptive_slam.conf", version_base="1.3"):
            cfg = compose("config", overrides=list(argv))
            validate(cfg)
    except AdaptiveSlamError as exc:
        return str(exc)
    except (HydraException, OmegaConfBaseException) as exc:
        return _one_line(exc)
    return None


if __name__ == "__main__":
    train_main()
