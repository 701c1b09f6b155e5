# @package _global_
# The shared-encoder multitask controller inside the LIO back-end: PPO on the keyframe and
# loop-trigger heads with their own value heads, the IMU-bias head supervised on the simulator's
# true biases (joint loss weights IMU/KF/LC = 0.5/1/1, the paper's), over simulated drives.
#   adaptive-slam train experiment=multitask_lio
# Deploy the result: adaptive-slam lio --data DIR --controller <run dir>/checkpoints/last
defaults:
  - override /env: lio_gate
  - override /reward: lio_gate
  - override /controller: ppo
  - override /trainer: ppo
  - override /encoder: shared_temporal

controller:
  algorithm:
    bias_loss_coef: 0.5
    imu_attends_context: true    # the paper's encoder: IMU and context tokens see each other
trainer:
  total_frames: 8192
