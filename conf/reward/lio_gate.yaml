# The multitask paper's keyframe and loop-closure rewards for the LIO back-end (Sec. III-D):
#   r^kf = a(α1‖Δp‖ + α2‖Δθ‖ + α3 q) − α4 a,    r^lc = a^lc V − β a^lc
# The paper gives no values: a keep breaks even at LIO-SAM's 1 m (α1 1 /m) or 0.2 rad (α2 5 /rad)
# for a registration quality q = 0.9 (α3 0.5, α4 1.45); a loop trigger pays off when more than one
# verification in five passes (β 0.2). The env standardises both with fixed statistics from the
# training drives and clips them to ±r_max.
defaults:
  - keyframe_schema
  - _self_

alpha1: 1.0
alpha2: 5.0
alpha3: 0.5
alpha4: 1.45
closure_reward: 1.0
beta: 0.2
r_max: 5.0
