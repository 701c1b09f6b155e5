"""TorchRL training and evaluation loops (installed as ``adaptive_slam.trainers``); the only code
that reads a Hydra ``DictConfig``. Empty in the first slice: the trainers arrive with the training
issue."""
