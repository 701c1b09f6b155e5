# Ray sweeps: `adaptive-slam train -m hydra/launcher=ray seed=0,1,2 ...` runs each job as a Ray
# task, on the local machine or on the cluster at ray.init.address (e.g. `ray start --head` then
# hydra.launcher.ray.init.address=auto). Needs `pip install hydra-ray-launcher` (not a
# dependency); without it, a sweep that selects this file stops with "Unknown plugin class :
# ...RayLauncher", and nothing else changes. This file replaces the plugin's `ray` config (its
# RayLauncherConf: ray.init = ray.init()'s arguments, ray.remote = @ray.remote's).
_target_: hydra_plugins.hydra_ray_launcher.ray_launcher.RayLauncher
ray:
  init:
    address: null                # null: start a local Ray; auto / ray://host:10001: join a cluster
  remote:
    num_cpus: 2                  # per job: the SLAM step and the learner
    num_gpus: 0
