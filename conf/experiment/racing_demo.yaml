# @package _global_
# The main job (`make run`): the racing paper's default — online SAC on the default track (IMS,
# embedded) for about two laps, next to the `initial_tuned` static configuration. Run both with
#   adaptive-slam train -m experiment=racing_demo controller=sac,static hydra/launcher=joblib
# and tabulate with `adaptive-slam summarize <sweep dir>`. SAC makes the paper's 10 gradient steps
# per scan inline; both runs took 10 min together on the 2-core development machine while other
# benchmarks were running (BENCHMARKS.md, section 9).
defaults:
  - override /env: race
  - override /reward: racing
  - override /trainer: online

env:
  track: IMS
  laps: 2
  standstill_s: 5.0              # the paper's 5 s standstill before the first lap (10 Hz: 50 scans)
trainer:
  total_steps: 2050              # the standstill + about two laps of IMS at 20–54 m/s
  checkpoint_every: 0
