# @package _global_
# The MinAtar study (docs/study.md, `python -m launch.study run`) on minatar3 (Breakout, SpaceInvaders,
# Seaquest): UniZero multitask at nlayer 1, 2, 4, UniZero single-task per game at nlayer 2 and MuZero
# multitask at the size of UniZero nlayer 2 (launch.study matches it), 3 seeds each: 21 runs, two at once
# with one torch thread each. Model and search as minatar_cpu (D=128, 4 heads, 16 encoder channels, the
# default env.minatar_obs, 16 simulations); `-- env.minatar_obs=frames` trains every run on frames.
#
# Budget: 20,000 env steps per game (5,000 updates), the same for every group: docs/learning.md's check
# learns Breakout at this budget. `python -m launch.study plan` projects the wall time from measured costs.
defaults:
  - override /tasks: minatar3
model:
  latent_dim: 128
  nlayer: 2
  nhead: 4
  encoder_channels: 16
  head_hidden: 128
  # MuZero only: its SSL projection sized to this latent, as in docs/learning.md's MuZero check
  # (the defaults 1024 / 512 go with the paper's 768-wide latent)
  ssl_proj_dim: 256
  ssl_pred_dim: 64
env:
  num_envs: 8
search:
  num_simulations: 16
train:
  env_steps: 20000  # per game
  task_batch_size: 16  # per game, multitask (MuZero's too); single-task runs use 32 (the paper's 64:32)
  buffer_capacity: 20000  # the whole run
  lr: 3.0e-4  # as minatar_cpu (UniZero; MuZero keeps its own, conf/model_kind/muzero.yaml)
  warmup_env_steps: 1000
  collect_steps_per_iter: 25  # 200 env steps per game between update phases
  checkpoint_interval: 2500  # a killed run loses at most 2,500 env steps per game
  device: cpu
eval:
  interval: 5000  # evaluations at 5k, 10k, 15k, 20k env steps per game
  episodes: 8
  max_episode_steps: 2000  # as minatar_cpu
logging:
  progress_interval_s: 30
