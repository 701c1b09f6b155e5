# The online loop of the racing paper: one action per scan for total_steps scans, learning while
# it runs (controller=sac / eigen_context) or not (controller=static); resumable from a checkpoint.
defaults:
  - online_schema
  - _self_

# Only what differs from run_online's defaults (the schema is made from its signature;
# `adaptive-slam train --cfg job` prints every key with its value).
_target_: adaptive_slam.trainers.builders.run_online
_partial_: true                  # the env, the controller and the logger are given at build time
total_steps: 3000                # scans (a global count: a resumed run continues up to it)
checkpoint_every: 1000           # scans between checkpoints in <run dir>/checkpoints (0: only the last)
keep_checkpoints: 3              # periodic checkpoints kept beside last, the newest (null: all)
resume: null                     # a checkpoint directory to resume from (e.g. .../checkpoints/last)
num_threads: 1                   # torch threads (≤ 0: leave torch's default); one keeps runs reproducible
