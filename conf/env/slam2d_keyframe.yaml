# @package _global_
# The multitask LiDAR-inertial paper's keyframe / loop-closure gate on the 2D ICP SLAM over the
# simulated hallway loop: two Bernoulli actions per scan (keep as keyframe, search for a loop).
# Brings reward=keyframe (the paper's alpha / beta weights). Controller: ppo.
defaults:
  - /env/slam2d_keyframe_schema@env
  - _self_
  - override /reward: keyframe

env:
  _target_: adaptive_slam.envs.factories.make_slam2d_keyframe_env
  seed: ${seed}
  max_scans: null              # scans per episode (null: the whole loop, ~312)
  max_steps: null              # decisions per episode (null: until the loop's end)
  reward: ${reward}
  world_seed: 0
  t_max: 16                    # motion tokens kept since the last keyframe (the IMU window)
  max_keyframe_gap_m: null     # safety rule: keep a scan this far from the last keyframe (null: 3x rule)
  max_keyframe_gap_rad: null
  two_stage: false             # also keep what the built-in rule keeps (K = K^H ∪ RL)
  slam: {}                     # overrides of Slam2DConfig: +env.slam.tracking.mode=scan2scan
  device: ${device}
