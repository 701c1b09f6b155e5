# Hydra primary config of `adaptive-slam localize`: simulate laps on a race track and localize
# them against the track's prior map with a static front-end configuration (`--params NAME` ==
# `frontend=NAME`, a file of conf/frontend/). Any key can be overridden as `key=value`, e.g.
# `frontend.params.voxel_size_m=2.0 scenario.drive.v_max_mps=40`.
defaults:
  - frontend: initial_tuned
  - _self_
laps: 1
seed: 0
out: outputs/localize
progress: true
stop_lap_on_failure: true   # a failed lap is not localized further (re-initialised next lap)
map_cache: null             # prior-map cache folder (default $ADAPTIVE_SLAM_CACHE or ~/.cache/adaptive-slam/maps)
scenario:
  track: IMS                # a name of ../shared/data/tracks (embedded: IMS) or a TUMFTM csv path
  line: raceline            # raceline | centre
  sensor: spinning64        # spinning64 | luminar_iris
  motion_distortion: true
  fail_threshold_m: 3.0
