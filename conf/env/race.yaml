# The racing paper's setting: laps of a simulated race track localized against the track's prior
# map by the 3D LiDAR front-end, whose parameters the controller adapts (one action per scan).
# Slow to start: the first run surveys the prior map (cached in map_cache). Brings reward=racing.
# The front-end is the group env/frontend (its files are localize's --params too): pick one with
# env/frontend=conservative, change a key with env.frontend.params.voxel_size_m=2,
# env.frontend.engine=p2pl or env.frontend.motion_prior=imu.
defaults:
  - race_schema
  - frontend: initial_tuned      # the starting configuration: a file of env/frontend/
  - _self_
  - override /reward@_global_.reward: racing   # the top-level reward group (this file is package env)

# Only what differs from make_race_env's defaults (the schema is made from its signature;
# `adaptive-slam train --cfg job` prints every key with its value).
_target_: adaptive_slam.envs.race.make_race_env
reward: ${reward}
context: ${controller.context}
seed: ${seed}
