# @package _global_
# debug=smoke for SAC on the shared encoder: SAC's shrink and a tiny encoder.
defaults:
  - smoke_sac
encoder:
  d_model: 16
  n_heads: 2
