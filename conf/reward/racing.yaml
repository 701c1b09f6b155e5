# The racing paper's reward (Sec. II-B) with its constants:
#   r = clip(w_res·(ρ_{t−1} − ρ_t) + k_icp·(budget − T) + n_match/n_down − P_low + Δc̄, −1, 1)
# T is the compute-cost model of the 3D front-end, already in (model) milliseconds, so that a run
# gives the same rewards on any machine; time_source=wall charges the measured ICP time instead.
defaults:
  - racing_schema
  - _self_

_target_: adaptive_slam.envs.reward.RewardConfig
w_res: 1.0
icp_budget_ms: 20.0          # the paper: 0.005·(20 − max(T, 0))
k_icp: 0.005
n_low: 100.0                 # N_low (not given in the paper; a 3D scan keeps thousands of points)
p_low: 0.5                   # P_low
time_source: compute_cost    # compute_cost | wall
cost_to_ms: 1.0              # the front-end's cost is in model-ms
clip: 1.0
