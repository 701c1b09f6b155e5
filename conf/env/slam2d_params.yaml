# @package _global_
# The racing paper's parameter-adaptation MDP on the 2D ICP SLAM over the simulated
# laboratory-and-hallway loop: one action per scan moves the tracker's parameters (max
# correspondence distance, max iterations, keyframe distance, local map size, min inlier ratio).
# Brings reward=slam2d, the reward calibrated for 2D matching times.
defaults:
  - /env/slam2d_params_schema@env
  - _self_
  - override /reward: slam2d

env:
  _target_: adaptive_slam.envs.factories.make_slam2d_param_env
  seed: ${seed}
  max_scans: null              # scans per episode (null: the whole loop, ~312)
  max_steps: null              # truncate episodes after this many steps (null: at the loop's end)
  reward: ${reward}
  context: ${controller.context}   # the controller decides what the state's score is
  world_seed: 0                # layout of the simulated world (episodes vary the noise only)
  pose_obs: increment          # increment | velocity | none
  param_names: null            # controlled parameters (null: all of Slam2D's param_space)
  carry_params: true           # parameters persist across episodes (deployment never restarts)
  include_params_in_obs: true
  info_keys: false             # reward terms under ("info", ...) in the tensordict
  slam: {}                     # overrides of Slam2DConfig: +env.slam.tracking.mode=scan2scan
  device: ${device}
