# Hydra primary config of `adaptive-slam localize`: simulate laps on a race track and localize
# them against the track's prior map with a static front-end configuration (`--params NAME` ==
# `frontend=NAME`: a file of conf/env/frontend/, the node `adaptive-slam train` composes as
# env.frontend). Any key can be overridden as `key=value`, e.g.
# `frontend.params.voxel_size_m=2.0 scenario.drive.v_max_mps=40`.
# Every key, type and numeric range is checked against
# adaptive_slam.lidar.localize_config.LocalizeCommandConfig before any work.
defaults:
  - env/frontend@frontend: initial_tuned
  - _self_
laps: 1
seed: 0
out: outputs/localize
progress: true
max_scans: null             # stop after this many scans (>= 1; a quick check of a track)
stop_lap_on_failure: true   # a failed lap is not localized further (re-initialised next lap)
map_cache: null             # prior-map cache folder (default $ADAPTIVE_SLAM_CACHE or ~/.cache/adaptive-slam/maps)
# the scenario tree mirrors adaptive_slam.lidar.race_scenario.ScenarioConfig (a test checks it)
scenario:
  track: IMS
  line: raceline
  sensor: spinning64
  motion_distortion: true
  world:
    seed: 0
    section_length_m: 250.0
    p_walled: 0.4
    p_open: 0.35
    p_mixed: 0.25
    sections: null
    start_kind: walled
    wall_height_m: 1.0
    wall_thickness_m: 0.5
    wall_gap_min_m: 0.0
    wall_gap_max_m: 3.0
    catch_fence_prob: 0.7
    fence_height_m: 4.0
    fence_pole_spacing_m: 4.0
    fence_pole_diameter_m: 0.1
    near_band_m: 30.0
    open_clear_min_m: 40.0
    open_clear_max_m: 80.0
    far_band_m: 40.0
    walled_density:
      poles: 3.0
      signs: 1.0
      grandstands: 0.3
      trees: 0.5
      light_towers: 0.3
    open_density:
      poles: 1.0
      signs: 0.3
      grandstands: 0.2
      trees: 3.0
      light_towers: 0.5
    mixed_density:
      poles: 1.5
      signs: 0.5
      grandstands: 0.15
      trees: 0.5
      light_towers: 0.2
    runoff_width_m: 100.0
    inner_clip_fraction: 0.8
    ground_resolution_m: 1.0
    ground_undulation_m: 0.3
    ground_wavelength_m: 100.0
    ground_components: 4
    ground_roughness_m: 0.005
    structure_jitter_m: 0.05
  drive:
    line: centre
    v_max_mps: 54.0
    v_min_mps: 20.0
    a_lat_mps2: 20.0
    a_accel_mps2: 8.0
    a_brake_mps2: 15.0
    speed_scale_jitter: 0.1
    sensor_height_m: 0.9
    rate_hz: 10.0
    laps: 1
    start_standstill_s: 0.0
    launch: false
    smoothing_m: 5.0
    speed_changes_per_lap: 6
  survey:
    spacing_m: 4.0
    voxel_m: 0.4
    max_range_m: 150.0
  fail_threshold_m: 3.0
