# @package _global_
# The multitask paper's keyframe / loop-closure gate on the 2D SLAM: PPO on the shared temporal
# encoder decides, at every scan of the simulated hallway loop, whether to keep it as a keyframe
# and whether to search for a loop closure.
#   adaptive-slam train experiment=multitask_ppo_2d
defaults:
  - override /env: slam2d_keyframe
  - override /reward: keyframe
  - override /controller: ppo
  - override /trainer: ppo
  - override /encoder: shared_temporal

env:
  t_max: 16
trainer:
  total_frames: 20000
