# @package _global_
# The racing paper's static baseline: the same laps, reward and logs as experiment=racing_sac
# with the front-end's initial parameters kept throughout.
#   adaptive-slam train experiment=racing_static
defaults:
  - override /env: race
  - override /reward: racing
  - override /controller: static
  - override /trainer: online

env:
  track: IMS
  laps: 1
  standstill_s: 5.0              # the paper's 5 s standstill before the first lap (10 Hz: 50 scans)
trainer:
  total_steps: 6000
