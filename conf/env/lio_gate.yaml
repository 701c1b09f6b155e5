# @package _global_
# The multitask paper's controller inside the LIO back-end (adaptive_slam.envs.lio_gate): one step
# per decision point of the LIO system over a simulated drive — the keyframe re-screening of every
# sweep the heuristic pre-filter rejects, the loop triggers of a new keyframe's two streams — with
# the IMU head supervised on the simulator's true biases. Brings reward=lio_gate. Controller: ppo
# (experiment=multitask_lio sets the IMU head's loss weight 0.5).
defaults:
  - /env/lio_gate_schema@env
  - _self_
  - override /reward: lio_gate

env:
  # Only what differs from make_lio_gate_env's defaults (`adaptive-slam train --cfg job` prints
  # every key). Training drives: KITTI 04 and 00's first 600 sweeps simulated with seeds 1 and 2
  # (the reported drives 01/02/03/05 use seed 0, so neither their trajectories nor their IMU
  # biases are seen in training), and the synthetic block (3 laps: the only revisits). Make them:
  #   adaptive-slam simulate-drive --poses ../shared/data/kitti-poses/04.txt --seed 1 --out outputs/train_drives/04s1
  #   (…/04.txt --seed 2 → 04s2; …/00.txt --frames 600 --seed 1 → 00s1, --seed 2 → 00s2)
  _target_: adaptive_slam.envs.lio_gate.make_lio_gate_env
  drives:
    - outputs/train_drives/04s1
    - outputs/train_drives/00s1
    - synthetic:2:700
    - outputs/train_drives/04s2
    - outputs/train_drives/00s2
  # the fixed standardisation statistics: computed over the training drives (H deciding) at the
  # start and kept in the checkpoint; env.stats_path=FILE reads them from FILE when it exists
  # and writes them there otherwise (a sweep of runs then computes them once)
  stats_path: null
  reward: ${reward}
  seed: ${seed}
  gate: {}                     # overrides of GateConfig: +env.gate.prefilter_translation_m=3
  lio: {}                      # overrides of LioConfig
  device: ${device}
