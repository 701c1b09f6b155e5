# @package _global_
# The multitask paper's controller: PPO on the shared temporal encoder (sizes in the encoder
# group) — Bernoulli keyframe / loop-trigger heads on env=slam2d_keyframe, a Gaussian head
# (incremental parameter updates) on env=race. Brings trainer=ppo. Its hyper-parameters are
# adaptive_slam.trainers.ppo.PpoConfig's defaults, the paper's (γ 0.99, λ 0.95, clip 0.2, entropy
# 0.01, gradient clip 1, Adam 3e-4 annealed to 0, minibatch 32, 10 epochs, Huber value loss,
# normalised advantages; rollout length 256); change one as controller.algorithm.KEY=VALUE.
defaults:
  - /controller/ppo_schema@controller
  - _self_
  - override /trainer: ppo

controller:
  name: ppo
  context: constrainability      # the race env's score (the keyframe env has none)
  algorithm:
    d_model: ${encoder.d_model}
    n_heads: ${encoder.n_heads}
