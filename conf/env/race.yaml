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

_target_: adaptive_slam.envs.race.make_race_env
track: IMS                   # a name of ../shared/data/tracks (embedded: IMS) or a TUMFTM csv
reward: ${reward}
context: ${controller.context}
seed: ${seed}
laps: 1                      # informational: an episode is one lap, trainer.total_steps the run
scenario: null               # overrides of lidar.race_scenario.ScenarioConfig, e.g. {world: {seed: 3}}
max_steps: null              # truncate episodes after this many scans
map_cache: null              # prior-map cache folder (null: $ADAPTIVE_SLAM_CACHE or ~/.cache)
pose_obs: increment          # increment | velocity | none
standstill_s: 0.0            # standstill before the first lap (the paper's 5 s warm start)
param_names: null            # controlled parameters (null: all of the front-end's param_space)
imu_window: 16               # IMU samples per observation (the shared encoder's tokens; 10 per scan)
along_track: false           # also the along-track checks (IMU / wheel-speed disagreement) in the state
