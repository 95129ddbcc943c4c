# @package _global_
# CPU learning check on MinAtar (docs/learning.md): small model, 16 simulations, MinAtar's own planes
# (env.minatar_obs=planes, the default), one core per run.
defaults:
  - override /tasks: minatar2
model:
  latent_dim: 128
  nlayer: 2
  nhead: 4
  encoder_channels: 16
  head_hidden: 128
env:
  num_envs: 8
search:
  num_simulations: 16
train:
  env_steps: 20000
  task_batch_size: 16
  buffer_capacity: 20000
  lr: 3.0e-4  # the paper's 1e-4 is for the large model; this small one learns faster at 3e-4
  warmup_env_steps: 1000
  collect_steps_per_iter: 25
  checkpoint_interval: 10000
  device: cpu
eval:
  # 4 evaluations (5k, 10k, 15k, 20k env steps), not 8: with the update 5x cheaper, a greedy 16-root
  # search per step of 8 episodes x 2 games up to 2,000 steps became the largest cost of the run.
  interval: 5000
  episodes: 8
  max_episode_steps: 2000
logging:
  progress_interval_s: 30
