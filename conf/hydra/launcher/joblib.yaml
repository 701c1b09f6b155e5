# Local sweeps: `adaptive-slam train -m reward.w_res=0.5,1,2 hydra/launcher=joblib` runs the jobs
# in 2 worker processes (hydra-joblib-launcher, a dependency). This file replaces the plugin's
# own `joblib` config (whose n_jobs is -1, one job per core): every key of its JobLibLauncherConf.
_target_: hydra_plugins.hydra_joblib_launcher.joblib_launcher.JoblibLauncher
n_jobs: 2                        # concurrent jobs; each SLAM + learner job uses one torch thread
backend: null
prefer: processes
require: null
verbose: 0
timeout: null
pre_dispatch: 2*n_jobs
batch_size: auto
temp_folder: null
max_nbytes: null
mmap_mode: r
