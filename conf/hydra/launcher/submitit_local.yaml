# Sweeps through submitit on this machine: `adaptive-slam train -m hydra/launcher=submitit_local
# seed=0,1 ...` runs each job as its own process through submitit's local executor, the same
# submission, pickling and result path as hydra/launcher=submitit_slurm on a cluster (try a sweep
# here before submitting it). hydra-submitit-launcher is a dependency. This file replaces the
# plugin's `submitit_local` config: every key of its LocalQueueConf.
_target_: hydra_plugins.hydra_submitit_launcher.submitit_launcher.LocalLauncher
submitit_folder: ${hydra.sweep.dir}/.submitit/%j
timeout_min: 60                  # one job (the local executor kills it past this)
cpus_per_task: 1                 # each SLAM + learner job uses one torch thread
gpus_per_node: 0
tasks_per_node: 1
mem_gb: 4
nodes: 1
name: ${hydra.job.name}
stderr_to_stdout: false
