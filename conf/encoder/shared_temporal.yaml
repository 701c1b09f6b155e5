# Sizes of the multitask paper's shared temporal encoder (causal attention + LSTM over the motion
# tokens and the context token; adaptive_slam.modules.SharedTemporalEncoder). Its input sizes come
# from the env's specs at build time. Used by controller=ppo.
defaults:
  - shared_temporal_schema
  - _self_

d_model: 64
n_heads: 4
