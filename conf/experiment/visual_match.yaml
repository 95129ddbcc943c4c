# @package _global_
# VisualMatch with the paper's long-term values (its hyperparameter table, "long-term" column, and its
# VisualMatch encoder table): `python -m unizero_mt.train +experiment=visual_match env.memory_length=60`.
# The training window H and the search context cover the whole episode of memory_length + 16 steps
# (the paper's "memory_length + 16"; the context holds H - 1 steps and the root); config validation
# refuses a window or context that cannot hold the episode.
defaults:
  - override /tasks: visual_match
env:
  memory_length: 60
  num_envs: 8
model:
  latent_dim: 64  # D
  nlayer: 2
  nhead: 4
  encoder_channels: 64  # the VisualMatch encoder's convs are 16, 32, 64 wide (model/visual_match_encoder.py)
  head_hidden: 64
search:
  infer_context: ${plus:${env.memory_length},15}
train:
  horizon: ${plus:${env.memory_length},16}
  task_batch_size: 64  # the paper's batch size, one task
  reanalyze_freq: 0.0  # buffer reanalyze off for the long-term benchmark (the paper's 0)
  buffer_capacity: 200000  # a row is ~100 bytes here; the paper keeps 1M
  env_steps: 200000
  warmup_env_steps: 2000
  collect_steps_per_iter: 25
  checkpoint_interval: 10000
eval:
  interval: 5000
  episodes: 32
logging:
  progress_interval_s: 30
