# @package _global_
# The racing paper's agent: SAC with automatic temperature tuning, learning online while it acts
# (one incremental parameter update per scan) on the constrainability-score context. Network
# sizes come from the env's specs; the run's seed / device are the top-level keys and
# checkpointing is the trainer's.
defaults:
  - /controller/sac_schema@controller
  - _self_
  - override /trainer: online

controller:
  name: sac
  context: constrainability      # the state's score: c ∈ [0, 1]^k (env.context follows this)
  algorithm:
    _target_: adaptive_slam.trainers.sac_online.SacConfig
    batch_size: 256
    buffer_size: 100000
    actor_lr: 3.0e-4
    critic_lr: 3.0e-4
    alpha_lr: 3.0e-4
    gamma: 0.99
    tau: 0.005
    init_alpha: 1.0
    target_entropy: auto         # auto (−dim A) or a number
    hidden: [256, 256]
    utd_ratio: 10.0              # gradient steps per scan (the paper: 100 Hz updates, 10 Hz scans)
    learner: inline              # inline (deterministic) | thread (asynchronous, as deployed)
    publish_every: 1             # thread learner: gradient steps between weight copies
    warm_start_steps: 50         # the paper's 5 s standstill at 10 Hz ...
    warm_start_action: policy    # ... with policy-driven interactions (the paper) | zero
    learning_starts: 10          # transitions before the first gradient step (sampled with replacement)
    random_steps: 0              # then uniformly random actions
    deterministic_eval: false
    loss_function: l2
