# @package _global_
# The racing paper's SAC with the multitask paper's shared temporal encoder in front of its actor
# and critics: the race env's IMU window as tokens, c and the parameters as the context token
# (sizes in the encoder group). Env: race (the one with an IMU). Same loop as controller=sac.
#   adaptive-slam train experiment=racing_sac controller=sac_encoder
defaults:
  - sac
  - _self_

controller:
  name: sac_encoder
  algorithm:
    network: shared_encoder
    d_model: ${encoder.d_model}
    n_heads: ${encoder.n_heads}
