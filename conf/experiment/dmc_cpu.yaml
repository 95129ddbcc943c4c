# @package _global_
# CPU learning check on DMControl (docs/learning.md): three cheap tasks, small model, 2 cores.
defaults:
  - override /tasks: dmc3
model:
  latent_dim: 128
  nlayer: 2
  nhead: 4
  head_hidden: 128
env:
  num_envs: 8
search:
  num_simulations: 16
train:
  env_steps: 20000
  task_batch_size: 16
  buffer_capacity: 25000  # more than the run collects: nothing is evicted
  lr: 3.0e-4
  warmup_env_steps: 1000
  collect_steps_per_iter: 25
  checkpoint_interval: 5000
  device: cpu
eval:
  interval: 5000
  episodes: 8
  max_episode_steps: 500
logging:
  progress_interval_s: 30
