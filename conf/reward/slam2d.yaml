# The racing paper's reward calibrated for the 2D ICP SLAM (same terms as reward/racing.yaml).
# Measured on the simulated hallway with the default parameters (150 scans): a 2D match takes
# T = 0.69 / 0.93 / 1.62 ms (5 / 50 / 95 %) and matches nearly every point (n_match/n_down ≈ 1).
# With the paper's budget (20 ms, k 0.005) the time term is a constant +0.095, the total ≈ 1.09
# and 99 % of the steps clip at +1: no signal left. A budget below the typical time keeps the
# total inside the clip (0.77 / 0.91 / 0.98, 3 % clipped) and makes the time term worth ~0.2 per
# ms, as much as the inlier ratio can vary.
defaults:
  - racing_schema
  - _self_

# What differs from RewardConfig's defaults (reward/racing.yaml):
icp_budget_ms: 0.5
k_icp: 0.2
n_low: 50.0                  # a 2D scan has ~360 points
cost_to_ms: 6.5e-4           # ms per point-iteration (Slam2D's compute_cost), fitted on the hallway
