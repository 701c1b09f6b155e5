"""TorchRL training and evaluation loops (installed as ``adaptive_slam.trainers``); the only code
that reads a Hydra ``DictConfig``. Empty in the first slice: the trainers arrive with the training
issue."""

from .checkpoint import atomic_dir, capture_rng_state, restore_rng_state
from .ppo import PpoConfig, PpoTrainer
from .run_logger import RunLogger, env_last_info, flatten_row, progress, step_row
from .sac_online import OnlineSacTrainer, SacConfig
from .static import Controller, StaticController, run_controller, run_static

__all__ = [
    "Controller",
    "OnlineSacTrainer",
    "PpoConfig",
    "PpoTrainer",
    "RunLogger",
    "SacConfig",
    "StaticController",
    "atomic_dir",
    "capture_rng_state",
    "env_last_info",
    "flatten_row",
    "progress",
    "restore_rng_state",
    "run_controller",
    "run_static",
    "step_row",
]
