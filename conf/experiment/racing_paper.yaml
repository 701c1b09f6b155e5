# @package _global_
# The racing paper's experiment (section III): 20 laps of the simulated IMS race at 20–54 m/s, each
# lap a new seed (speed programme, sensor noise, structure jitter); a lap fails at 3 m error and
# the next lap starts from ground truth. Online SAC learns across the laps (5 s standstill warm
# start before the first). The four rows of BENCHMARKS.md section 9:
#   adaptive-slam train experiment=racing_paper controller=static
#   adaptive-slam train experiment=racing_paper controller=static env/frontend=conservative
#   adaptive-slam train experiment=racing_paper controller=sac
#   adaptive-slam train experiment=racing_paper controller=eigen_context
defaults:
  - override /env: race
  - override /reward: racing
  - override /trainer: online

env:
  track: IMS
  laps: 20
  standstill_s: 5.0
trainer:
  total_steps: 200000            # a bound only: the run ends after max_episodes laps
  max_episodes: 20
  checkpoint_every: 5000
