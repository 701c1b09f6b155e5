# Hydra primary config of `adaptive-slam slam2d`. Every flag of the command maps to one key here
# (`--mode scan2scan` == `slam.tracking.mode=scan2scan`); any key can be overridden on the command
# line as `key=value`. Every key, type and numeric range (each number has its domain) is checked
# against adaptive_slam.slam2d.config.Slam2DCommandConfig before any work; a new key (+key=1) too.
log: sim:hallway        # CARMEN log (.log/.gz), RPLIDAR CSV or folder, or sim:hallway / sim:room
out: outputs/slam2d
reference: null         # TUM/KITTI file, a log with pose fields, or "log" (the input's pose fields)
relations: null         # Freiburg .relations file
relations_time_offset_s: 0.0      # subtracted from the relations' timestamps (a log re-timed)
relations_time_tolerance_s: 0.001 # a relation's end matches the scan nearest in time within this
lenient: false          # skip and count malformed log lines instead of stopping
scan_topic: /scan       # a ROS 2 bag's sensor_msgs/msg/LaserScan topic
odom_topic: /odom       # a ROS 2 bag's nav_msgs/msg/Odometry topic ("" for none)
interpolate_odometry: true  # a CARMEN log's ODOM stream at each scan's timestamp (false: the
                        # laser line's own odometry fields, the last reading before the scan)
view: false             # live matplotlib window
snapshot_every: 0       # >0: headless PNG snapshots every N scans under OUT/snapshots
view_extent: null       # [xmin, xmax, ymin, ymax] m of the view and snapshots (null: from the
                        # log's odometry); the limits still grow if the estimate leaves them
progress: true
seed: 0                 # seed of the simulated logs
localization:           # --localize-on DIR: track the log on DIR/map.npy (no map update)
  map: null             # a slam2d output folder; null: map as usual
  initial_x_m: 0.0      # the first scan's search starts here, in that map's frame
  initial_y_m: 0.0
  initial_theta_rad: 0.0
  global_search: false  # true: the start is unknown (kidnapped robot), searched over the whole map
  min_inlier_ratio: 0.5  # a keyframe (a scan) matching the map worse is not anchored (keeps its prediction)
  local_slam: true      # the SLAM in the map's frame, keyframes anchored to the map; false: scan-by-scan ICP
  anchor_sigma_xy_m: 0.5       # a keyframe's anchor on the map: standard deviations (local_slam)
  anchor_sigma_theta_rad: 0.1
slam:
  scan_filter:
    min_range_m: 0.1
    max_range_m: null
    min_quality: 0.0
    min_points: 10
  tracking:
    variant: gn_p2pl
    mode: scan2map
    icp:
      max_iterations: 30
      tolerance: 1.0e-06
      max_correspondence_distance_m: 0.5
      robust_kernel: huber
      kernel_scale_m: 0.1
      normal_neighbours: 5
      min_correspondences: 3
      max_step_m: 0.2
      max_step_rad: 0.1
      degeneracy_ratio: null
    correlative:
      window_xy_m: 1.6
      window_theta_rad: 1.0471975511965976
      angular_step_rad: 0.017453292519943295
      resolution_m: 0.05
      coarse_factor: 8
      sigma_m: 0.08
      max_points: 150
      max_range_m: 20.0
      prior_sigma_xy_m: null
      prior_sigma_theta_rad: null
    fallback: auto
    fallback_margin: 0.0
    local_hypotheses: all
    inlier_distance_m: 0.1
    min_inlier_ratio: null
    use_odometry: null       # null: on when the log carries odometry (--no-odometry: LiDAR only)
    local_map_keyframes: 15
    local_map_voxel_m: 0.05
    keyframe_distance_m: 0.3
    keyframe_angle_rad: 0.26
    min_information_ratio: 0.001
    motion_prior: drive_or_turn
    degenerate_ratio: 0.05
    turn_threshold_rad: 0.25
    speed_window: 20
    slide_check: null        # null: on in scan2map, off in scan2scan
    slide_check_m: 0.3       # a good ICP result this far from its guess is checked against the rest
    prior_weight_per_m: 0.05 # candidates rank by inlier ratio less this per metre from the prediction
    odometry_prior_weight_per_m: 0.3  # ... instead, with use_odometry (a far better prediction)
    prior_m_per_rad: 1.0     # ... counting a radian of rotation as this many metres
    revise_previous: false   # keep a scan's runner-up pose and let the next scan decide
    revision_margin: 0.15    # ... a runner-up ranks within this of the chosen pose
    rival_min_m: 0.3         # ... and lies more than this
    rival_min_rad: 0.05      # ... or this from it
    correlative_peaks: 1     # distinct peaks of the correlative search refined and ranked
    correlative_peak_ratio: 0.9  # ... each scoring at least this share of the best
    free_space_weight: 0.0   # rank less this times the share of points in seen-through space
    free_space_margin_m: 0.3 # ... a point this much short of a keyframe's beam is seen through
    free_space_min_range_m: 1.0  # ... points nearer the sensor are not tested (people, doors)
  map_filter:
    d_min_m: 0.1
    outlier_radius_m: 0.25
    outlier_min_neighbours: 1
  loop_closure:
    enabled: null
    search_radius_m: 5.0
    min_separation_keyframes: 30
    max_candidates: 2
    submap_half_width: 5
    window_xy_m: 1.5
    window_theta_rad: 0.5
    min_inlier_ratio: 0.85
    min_correlative_score: 0.5
    ambiguity_ratio: 0.9       # a second distinct correlative peak this good rejects the closure
    attempt_every: 3
    max_correction_m: 0.3
    correction_m_per_m: 0.05
    odometry_correction_m_per_m: 0.01  # ... instead, with use_odometry (null: the same)
    max_correction_rad: 0.1
    correction_rad_per_m: 0.005
    max_residual_m: 0.3
    max_residual_rad: 0.05
    track_loop_submaps: true     # scan-to-map also aligns to the submaps of recent closures
  pose_graph:
    odom_sigma_xy_m: 0.05
    odom_sigma_theta_rad: 0.01
    loop_sigma_xy_m: 0.05
    loop_sigma_theta_rad: 0.01
    loop_cauchy_k: 3.0
    relinearize_skip: 1
    wheel_factors: false         # with use_odometry: a wheel-odometry edge between keyframes ...
    wheel_sigma_xy_m: 0.01       # ... σ_xy = this + wheel_sigma_xy_per_m × distance
    wheel_sigma_xy_per_m: 0.05
    wheel_sigma_theta_rad: 0.005 # ... σ_θ = this + per_rad × |turn| + per_m × distance
    wheel_sigma_theta_per_rad: 0.1
    wheel_sigma_theta_per_m: 0.02
    wheel_slip_sigmas: 4.0       # ... left out (a wheel slip) beyond this Mahalanobis distance
  grid:                    # map.pgm + map.yaml (ROS map_server / Nav2), from every keyframe's beams
    resolution_m: 0.05     # cell size
    p_hit: 0.7             # log-odds update of a beam's end cell (OctoMap's sensor model) ...
    p_miss: 0.4            # ... and of each cell the beam crosses
    p_min: 0.12            # clamping of every cell's probability
    p_max: 0.97
    occupied_thresh: 0.65  # map.yaml: occupied above this probability
    free_thresh: 0.196     # ... free below this, unknown between
