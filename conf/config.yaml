# Primary config of `adaptive-slam train` (adaptive_slam.trainers.hydra_app): a run is
# env × controller × trainer, each a group (one file per option), plus the reward, the encoder of
# the PPO controller and the logger. Pick an option with `group=option`, change a key with
# `group.key=value`; every key and type is checked against the dataclass schemas of
# adaptive_slam.trainers.schemas before any work starts. Examples:
#   adaptive-slam train env=race controller=eigen_context
#   adaptive-slam train experiment=racing_sac debug=smoke
#   adaptive-slam train -m reward.w_res=0.5,1,2 hydra/launcher=joblib
# Everything a run writes goes to its Hydra output dir (hydra.run.dir, or the sweep's job dir).
defaults:
  - train_schema
  - _self_
  # The order matters where one option selects another: trainer before controller (controller=ppo
  # brings trainer=ppo) and reward before env (each env brings its calibrated reward). A choice
  # on the command line always wins over these.
  - trainer: online
  - reward: slam2d
  - env: slam2d_params
  - controller: sac
  - encoder: shared_temporal
  - logger: csv
  - experiment: null
  - debug: null
  # debug=smoke's shrink of the controller's own sizes (debug_controller/smoke_<controller>.yaml)
  - optional debug_controller: ${debug}_${controller}
  # and of the env's data, where the env needs data a fresh clone lacks (debug_env/smoke_<env>.yaml)
  - optional debug_env: ${debug}_${env}
  # `adaptive-slam train --help`: the user-facing groups and their options (hydra/help/train.yaml)
  - override hydra/help: train

seed: 0          # seeds the env's episodes and the learner (torch)
device: cpu      # torch device of the networks

hydra:
  job:
    name: train
    chdir: false
  run:
    dir: outputs/train/${now:%Y-%m-%d}/${now:%H-%M-%S}
  sweep:
    dir: outputs/multirun/${now:%Y-%m-%d}/${now:%H-%M-%S}
    subdir: ${hydra.job.num}
