# @package _global_
# The racing paper's main setting: online SAC adapts the 3D LiDAR front-end's parameters on the
# constrainability context while it localizes laps of the simulated IMS race, with the paper's
# reward constants (budget 20 ms, k_icp 0.005).
#   adaptive-slam train experiment=racing_sac
#   adaptive-slam train experiment=racing_sac controller=eigen_context   # the eigenvalue baseline
#   adaptive-slam train experiment=racing_sac controller.algorithm.learner=thread   # as deployed
defaults:
  - override /env: race
  - override /reward: racing
  - override /controller: sac
  - override /trainer: online

env:
  track: IMS
  laps: 1
  standstill_s: 5.0              # the paper's 5 s standstill before the first lap (10 Hz: 50 scans)
trainer:
  total_steps: 6000
  checkpoint_every: 1000
