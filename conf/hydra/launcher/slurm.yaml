# Multirun on Slurm: `python -m unizero_mt.train -m hydra/launcher=slurm model.nlayer=4,8,12 ...`.
# submitit_slurm with training-sized defaults: its own are a 60-minute limit and no requeue.
# Override any key on the command line, e.g. hydra.launcher.partition=gpu hydra.launcher.account=proj.
defaults:
  - submitit_slurm

timeout_min: 1440
max_num_timeout: 3  # requeues after a timeout; the job resumes from its run folder's last checkpoint
signal_delay_s: 300  # time to finish the current step before the limit
cpus_per_task: 8
gpus_per_node: 1
tasks_per_node: 1
mem_gb: 64
additional_parameters:
  requeue: true
