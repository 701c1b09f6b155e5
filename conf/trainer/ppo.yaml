# PPO's batch loop: collect frames_per_batch frames (controller.algorithm), then epochs of
# minibatch updates, until total_frames frames; the last checkpoint in <run dir>/checkpoints/last.
defaults:
  - ppo_schema
  - _self_

# Only what differs from run_ppo's defaults (the schema is made from its signature;
# `adaptive-slam train --cfg job` prints every key with its value).
_target_: adaptive_slam.trainers.builders.run_ppo
_partial_: true                  # the env, the controller and the logger are given at build time
total_frames: 20000              # a global count: a resumed run continues up to it
resume: null                     # a checkpoint directory to resume from (.../checkpoints/last)
num_threads: 1
