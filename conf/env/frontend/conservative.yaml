# Static front-end configuration "conservative" (the racing paper's Static*): robust and heavy.
# Fine voxels, the full range, a wide search radius and frequent submap updates keep distant and
# small structure, at a clearly higher cost per scan.
engine: gicp                 # gicp | p2pl | p2pl_p2p | plane_icp | icp | kiss_icp (BENCHMARKS.md §5–6)
params:
  voxel_size_m: 1.0
  edge_threshold: 0.005
  planar_threshold: 0.002
  max_correspondence_distance_m: 2.0
  map_update_interval: 2
  keyframe_spacing_m: 5.0
  max_range_m: 120.0
  max_iterations: 25
min_range_m: 2.0
submap_margin_m: 20.0
feature_half_window: 5
deskew: true
n_low: 200
residual_jump_factor: 3.0
num_threads: 1
motion_smoothing: 0.5
motion_prior: constant_velocity   # constant_velocity (the paper's) | imu (IMU-propagated, BENCHMARKS §9)
imu_velocity_gain: 0.3
score_max_points: 1000
