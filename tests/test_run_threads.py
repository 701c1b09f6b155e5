"""A run sets torch's intra-op threads from ``trainer.num_threads`` at its start, for every
controller (the static one too): the encoder's per-decision latency depends on it when other
processes share the cores (README, "Reusing the shared temporal encoder")."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from adaptive_slam.trainers.builders import train
from adaptive_slam.trainers.schemas import register_configs
from hydra import compose, initialize_config_module

register_configs()


@pytest.mark.parametrize(("num_threads", "expected"), [(1, 1), (0, 3)])
def test_a_static_run_sets_the_trainers_threads(
    tmp_path: Path, num_threads: int, expected: int
) -> None:
    before = torch.get_num_threads()
    torch.set_num_threads(3)  # neither torch's default here nor the trainer's
    try:
        with initialize_config_module("adaptive_slam.conf", version_base="1.3"):
            cfg = compose(
                "config",
                overrides=[
                    "debug=smoke",
                    "controller=static",
                    f"trainer.num_threads={num_threads}",
                ],
            )
        summary = train(cfg, tmp_path)
        assert summary["steps"] > 0
        assert torch.get_num_threads() == expected  # <= 0 leaves the process's setting
    finally:
        torch.set_num_threads(before)


def test_the_shipped_trainers_use_one_thread() -> None:
    with initialize_config_module("adaptive_slam.conf", version_base="1.3"):
        for trainer in ("online", "ppo"):
            cfg = compose("config", overrides=[f"trainer={trainer}"])
            assert cfg.trainer.num_threads == 1, trainer
