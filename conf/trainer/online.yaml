# The online loop of the racing paper: one action per scan for total_steps scans, learning while
# it runs (controller=sac / eigen_context) or not (controller=static); resumable from a checkpoint.
defaults:
  - online_schema
  - _self_

_target_: adaptive_slam.trainers.builders.run_online
_partial_: true                  # the env, the controller and the logger are given at build time
total_steps: 3000                # scans (a global count: a resumed run continues up to it)
max_episodes: 0                  # also stop once this many episodes (laps) ended (0: no limit)
checkpoint_every: 1000           # scans between checkpoints in <run dir>/checkpoints (0: only the last)
keep_checkpoints: 3              # periodic checkpoints kept beside last, the newest (null: all)
resume: null                     # a checkpoint directory to resume from (e.g. .../checkpoints/last)
num_threads: 1                   # torch threads (≤ 0: leave torch's default); one keeps runs reproducible
progress: true                   # a progress bar when stderr is a terminal
