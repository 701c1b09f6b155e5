# @package _global_
# debug=smoke for the static baseline.
trainer:
  total_steps: 12
