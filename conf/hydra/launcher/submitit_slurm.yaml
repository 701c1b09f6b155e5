# Slurm sweeps: `adaptive-slam train -m hydra/launcher=submitit_slurm seed=0,1,2 ...` submits one
# job per run as a Slurm array (hydra-submitit-launcher is a dependency; hydra/launcher=
# submitit_local runs the same submission path on this machine, tests/test_launchers.py runs a
# sweep through it). This file replaces the plugin's `submitit_slurm` config: keys not set
# here are not passed to sbatch (see the plugin's SlurmQueueConf for the others, e.g. qos, gres).
# Set the cluster's values on the command line: hydra.launcher.partition=gpu hydra.launcher.account=me
_target_: hydra_plugins.hydra_submitit_launcher.submitit_launcher.SlurmLauncher
submitit_folder: ${hydra.sweep.dir}/.submitit/%j
timeout_min: 240                 # one run: a few thousand scans of SLAM plus the learner
cpus_per_task: 2                 # the SLAM step and the learner
gpus_per_node: 0                 # the networks are small: CPU is enough (device=cpu)
tasks_per_node: 1
mem_gb: 8
nodes: 1
name: ${hydra.job.name}
partition: null
account: null
signal_delay_s: 120
max_num_timeout: 0               # >0 resubmits on timeout: pair with trainer.resume
additional_parameters: {}
array_parallelism: 64            # jobs of the array running at once
setup: null                      # shell lines run before srun, e.g. ["source .venv/bin/activate"]
