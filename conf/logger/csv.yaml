# The run's steps.csv, episodes.csv, updates.csv, summary.json and PNG plots, written into the
# Hydra output dir (adaptive_slam.trainers.run_logger.RunLogger; the dir is given at build time).
defaults:
  - csv_schema
  - _self_

# Only what differs from RunLogger's defaults (the schema is made from its signature;
# `adaptive-slam train --cfg job` prints every key with its value).
_target_: adaptive_slam.trainers.run_logger.RunLogger
_partial_: true
