# @package _global_
# debug=smoke for env=lio_gate: a short synthetic drive instead of the simulated KITTI drives (a
# fresh clone has none), its statistics from 40 sweeps.
env:
  drives:
    - synthetic:2:60
  max_sweeps: 40
  stats_sweeps: 40
