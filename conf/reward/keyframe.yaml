# The multitask paper's keyframe and loop-closure rewards (Sec. III-D):
#   r^kf = a(α1‖Δp‖ + α2‖Δθ‖ + α3 q) − α4 a,    r^lc = a^lc V − β a^lc
# The paper gives no values: the defaults of adaptive_slam.envs.keyframe_gate.KeyframeRewardConfig
# (the schema is made from it) put the break-even of a keep at about the built-in rule's
# thresholds (0.3 m, 0.26 rad) for q ≈ 0.95 — α1 2 /m, α2 2.4 /rad, α3 0.4, α4 1 — and make a loop
# search pay off when more than one in five verifications closes a loop (closure_reward 1, β 0.2);
# no keyframe budget (keyframes_per_m null, over_budget_penalty 0) and no clip (r_max null).
defaults:
  - keyframe_schema
  - _self_
