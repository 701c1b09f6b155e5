# `adaptive-slam train --help` (Hydra's help, config.yaml selects this file): the user-facing
# config groups with their options, then the composed config. `${train_options:GROUP}` (a resolver
# of adaptive_slam.trainers.hydra_app) lists a group's option files, the chosen option in
# brackets; the schema nodes of the ConfigStore and debug_controller (config.yaml picks it from
# debug and controller) are not options a user picks, so they are not listed.
app_name: adaptive-slam train

header: |
  adaptive-slam train: one training or baseline run (TorchRL + Hydra), env x controller x trainer,
  composed from the config groups below; every key is checked before any work starts.

  Usage: adaptive-slam train [-m] [group=option ...] [key=value ...]

footer: |
  Flags (before the overrides):
    -m, --multirun   one job per combination of comma-separated values (a sweep)
    --cfg job        print the composed config and run nothing
    --hydra-help     Hydra's own flags and groups

  Examples:
    adaptive-slam train experiment=racing_sac debug=smoke
    adaptive-slam train -m seed=0,1 debug=smoke hydra/launcher=joblib

template: |
  ${hydra.help.header}
  == Configuration groups ==
  Choose one option per group with group=option; the option in [brackets] is the one chosen:
  the default, or the one your overrides pick (e.g. adaptive-slam train env=race --help).

    env             ${train_options:env}
    controller      ${train_options:controller}
    trainer         ${train_options:trainer}
    reward          ${train_options:reward}
    encoder         ${train_options:encoder}
    logger          ${train_options:logger}
    experiment      ${train_options:experiment}
    debug           ${train_options:debug}
    hydra/launcher  ${train_options:hydra/launcher}

  == Config ==
  Override any key of the composed config with key=value (e.g. trainer.total_steps=600):

  $CONFIG
  ${hydra.help.footer}
