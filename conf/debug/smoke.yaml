# @package _global_
# Shrink any run to seconds (short episodes, a few steps, tiny networks) to check that it runs end
# to end: `adaptive-slam train ... debug=smoke`. The controller's own sizes are shrunk by
# debug_controller/smoke_<controller>.yaml, picked by config.yaml.
env:
  max_steps: 8                   # decisions per episode (the 2D sources simulate only these scans)
logger:
  flush_every: 10
