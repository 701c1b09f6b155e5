# @package _global_
# The multitask paper's controller: PPO on Bernoulli keyframe / loop-trigger heads over the shared
# temporal encoder (sizes in the encoder group). Env: slam2d_keyframe. Brings trainer=ppo.
defaults:
  - /controller/ppo_schema@controller
  - _self_
  - override /trainer: ppo

controller:
  name: ppo
  context: constrainability      # not read by the keyframe env
  algorithm:
    _target_: adaptive_slam.trainers.ppo.PpoConfig
    gamma: 0.99
    lmbda: 0.95
    clip_epsilon: 0.2
    entropy_coef: 0.01
    critic_coef: 1.0
    max_grad_norm: 1.0
    lr: 3.0e-4                   # Adam, annealed linearly to 0 over the run
    minibatch_size: 32
    epochs: 10
    frames_per_batch: 256        # the rollout length L of a batch
    loss_critic_type: smooth_l1  # Huber
    normalize_advantage: true
    d_model: ${encoder.d_model}
    n_heads: ${encoder.n_heads}
    bias_loss_coef: 0.0          # stays 0 on the 2D SLAM: its motion tokens carry no IMU bias
