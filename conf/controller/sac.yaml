# @package _global_
# The racing paper's agent: SAC with automatic temperature tuning, learning online while it acts
# (one incremental parameter update per scan) on the constrainability-score context. Its
# hyper-parameters are adaptive_slam.trainers.sac_online.SacConfig's defaults (the schema is made
# from it: batch 256, buffer 100k, Adam 3e-4, γ 0.99, τ 0.005, hidden [256, 256], utd_ratio 10 —
# the paper's 100 Hz updates against 10 Hz scans —, learner inline, a 50-scan policy-driven warm
# start, learning_starts 10); change one as controller.algorithm.KEY=VALUE. Network sizes come
# from the env's specs; the run's seed / device are the top-level keys and checkpointing is the
# trainer's.
defaults:
  - /controller/sac_schema@controller
  - _self_
  - override /trainer: online

controller:
  name: sac
  context: constrainability      # the state's score: c ∈ [0, 1]^k (env.context follows this)
