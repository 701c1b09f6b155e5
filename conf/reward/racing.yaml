# The racing paper's reward (Sec. II-B) with its constants, the defaults of
# adaptive_slam.envs.reward.RewardConfig (the schema is made from it):
#   r = clip(w_res·(ρ_{t−1} − ρ_t) + k_icp·(budget − T) + n_match/n_down − P_low + Δc̄, −1, 1)
# w_res 1, icp_budget_ms 20 and k_icp 0.005 (the paper: 0.005·(20 − max(T, 0))), n_low 100 (N_low,
# not given in the paper; a 3D scan keeps thousands of points), p_low 0.5, clip 1. T is the
# compute-cost model of the 3D front-end, already in (model) milliseconds (cost_to_ms 1), so that
# a run gives the same rewards on any machine; time_source=wall charges the measured ICP time.
# Not the paper's, off (w_gap 0): reward.w_gap=W subtracts p_gap = W·min(max(g − gap_m_s, 0) /
# gap_m_s, 1) for the wheel-speed gap g [m/s] of env.along_track=true (gap_m_s 1.5; BENCHMARKS §9).
defaults:
  - racing_schema
  - _self_
