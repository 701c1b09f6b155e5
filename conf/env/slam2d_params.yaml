# @package _global_
# The racing paper's parameter-adaptation MDP on the 2D ICP SLAM over the simulated
# laboratory-and-hallway loop: one action per scan moves the tracker's parameters (max
# correspondence distance, max iterations, keyframe distance, local map size, min inlier ratio).
# Brings reward=slam2d, the reward calibrated for 2D matching times.
defaults:
  - /env/slam2d_params_schema@env
  - _self_
  - override /reward: slam2d

env:
  # Only what differs from make_slam2d_param_env's defaults (the schema is made from its signature;
  # `adaptive-slam train --cfg job` prints every key with its value).
  _target_: adaptive_slam.envs.factories.make_slam2d_param_env
  seed: ${seed}
  reward: ${reward}
  context: ${controller.context}   # the controller decides what the state's score is
  slam: {}                     # overrides of Slam2DConfig: +env.slam.tracking.mode=scan2scan
  device: ${device}
