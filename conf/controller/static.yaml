# @package _global_
# The static baseline: the pipeline keeps the parameters it starts with (zero actions), under the
# same online loop, logger and reward as the learning controllers, so the runs compare directly.
# Runs on every env (on slam2d_keyframe the zeros mean "skip" and "no loop search"). Its config is
# adaptive_slam.trainers.static.StaticConfig (no hyper-parameters).
defaults:
  - /controller/static_schema@controller
  - _self_
  - override /trainer: online

controller:
  name: static
  context: constrainability      # not read by the controller; keeps the env's state comparable
