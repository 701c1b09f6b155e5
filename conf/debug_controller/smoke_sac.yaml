# @package _global_
# debug=smoke for SAC: updates start after a few scans, on tiny networks; two checkpoints.
controller:
  algorithm:
    batch_size: 8
    buffer_size: 64
    hidden: [16, 16]
    utd_ratio: 1.0
    warm_start_steps: 4
    learning_starts: 4
    random_steps: 4
trainer:
  total_steps: 20
  checkpoint_every: 10
