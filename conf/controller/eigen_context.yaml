# @package _global_
# The racing paper's baseline: the same SAC, whose state holds the raw, unscaled eigenvalues of
# JᵀJ instead of the constrainability score (env.context follows controller.context).
defaults:
  - sac
  - _self_

controller:
  name: eigen_context
  context: eigenvalues
