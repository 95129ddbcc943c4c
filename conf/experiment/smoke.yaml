# @package _global_
# Tiny preset: the same code on a CPU in a few minutes (atari8 by default).
model:
  latent_dim: 64
  nlayer: 1
  nhead: 2
  encoder_channels: 16
  head_hidden: 64
env:
  num_envs: 2
search:
  num_simulations: 4
train:
  env_steps: 1000
  task_batch_size: 4
  buffer_capacity: 2000
  warmup_env_steps: 60
  collect_steps_per_iter: 20
  checkpoint_interval: 500
  replay_ratio: 0.05
  device: cpu
eval:
  interval: 500
  episodes: 2
  max_episode_steps: 200
