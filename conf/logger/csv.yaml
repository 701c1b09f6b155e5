# The run's steps.csv, episodes.csv, updates.csv, summary.json and PNG plots, written into the
# Hydra output dir (adaptive_slam.trainers.run_logger.RunLogger; the dir is given at build time).
defaults:
  - csv_schema
  - _self_

_target_: adaptive_slam.trainers.run_logger.RunLogger
_partial_: true
plots: true
fail_threshold_m: 3.0        # an episode fails when the position error exceeds this (the paper: 3 m)
flush_every: 1000            # steps between CSV rewrites (and at every episode end)
