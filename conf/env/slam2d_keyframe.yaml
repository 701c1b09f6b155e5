# @package _global_
# The multitask LiDAR-inertial paper's keyframe / loop-closure gate on the 2D ICP SLAM over the
# simulated hallway loop: two Bernoulli actions per scan (keep as keyframe, search for a loop).
# Brings reward=keyframe (the paper's alpha / beta weights). Controller: ppo.
defaults:
  - /env/slam2d_keyframe_schema@env
  - _self_
  - override /reward: keyframe

env:
  # Only what differs from make_slam2d_keyframe_env's defaults (the schema is made from its signature;
  # `adaptive-slam train --cfg job` prints every key with its value).
  _target_: adaptive_slam.envs.factories.make_slam2d_keyframe_env
  seed: ${seed}
  reward: ${reward}
  slam: {}                     # overrides of Slam2DConfig: +env.slam.tracking.mode=scan2scan
  device: ${device}
