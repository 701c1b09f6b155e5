# The multitask paper's keyframe and loop-closure rewards (Sec. III-D):
#   r^kf = a(α1‖Δp‖ + α2‖Δθ‖ + α3 q) − α4 a,    r^lc = a^lc V − β a^lc
# The paper gives no values: these put the break-even of a keep at about the built-in rule's
# thresholds (0.3 m, 0.26 rad) for q ≈ 0.95, and make a loop search pay off when more than one in
# five verifications closes a loop (see KeyframeRewardConfig).
defaults:
  - keyframe_schema
  - _self_

_target_: adaptive_slam.envs.keyframe_gate.KeyframeRewardConfig
alpha1: 2.0                  # per metre since the last keyframe
alpha2: 2.4                  # per radian
alpha3: 0.4                  # match quality q (inlier ratio)
alpha4: 1.0                  # redundancy cost of a keyframe
closure_reward: 1.0          # V of an accepted closure
beta: 0.2                    # cost of a verification
keyframes_per_m: null        # not in the paper: a keyframe budget (null: none)
over_budget_penalty: 0.0
r_max: null                  # symmetric clip of each reward (null: none)
