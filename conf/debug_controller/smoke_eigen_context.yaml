# @package _global_
# debug=smoke for the eigenvalue-context SAC: the same shrink as SAC's.
defaults:
  - smoke_sac
