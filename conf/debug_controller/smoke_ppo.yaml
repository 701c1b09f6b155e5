# @package _global_
# debug=smoke for PPO: two batches of 16 frames, one epoch, a tiny encoder.
controller:
  algorithm:
    frames_per_batch: 16
    minibatch_size: 8
    epochs: 1
encoder:
  d_model: 16
  n_heads: 2
trainer:
  total_frames: 32
