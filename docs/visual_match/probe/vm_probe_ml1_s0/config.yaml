tasks:
  name: visual_match
  games:
  - VisualMatch
  full_action_space: false
env:
  backend: ale_vector
  num_envs: 8
  frame_skip: 4
  noop_max: 30
  max_episode_frames: 108000
  life_loss: episode
  clip_rewards: true
  num_threads: 1
  dmc_action_repeat: 2
  dmc_episode_frames: 1000
  memory_length: 1
model:
  latent_dim: 64
  nlayer: 2
  nhead: 4
  dropout: 0.1
  encoder_channels: 64
  encoder_res_blocks: 1
  latent_norm: simnorm
  simnorm_dim: 8
  simnorm_temperature: 1.0
  head_hidden: 64
  heads: per_task
  support_bins: 101
  support_eps: 0.001
search:
  num_simulations: 50
  num_sampled_actions: 20
  c1: 1.25
  c2: 19652.0
  dirichlet_alpha: 0.3
  noise_weight: 0.25
  temperature: 0.25
  discount: 0.997
  infer_context: 16
train:
  env_steps: 4000
  horizon: 17
  task_batch_size: 64
  td_steps: 5
  discount: 0.997
  lr: 0.0001
  weight_decay: 0.0001
  adam_beta1: 0.9
  adam_beta2: 0.95
  grad_clip: 5.0
  replay_ratio: 0.25
  reanalyze_interval: 0
  reanalyze_batch_size: 160
  reanalyze_partition: 0.75
  target: soft
  target_momentum: 0.05
  hard_update_interval: 100
  latent_loss: group_kl
  latent_coef: 10.0
  reward_coef: 1.0
  policy_coef: 1.0
  value_coef: 0.5
  entropy_coef: 0.0001
  buffer_capacity: 200000
  warmup_env_steps: 2000
  collect_steps_per_iter: 25
  checkpoint_interval: 1000
  keep_checkpoints: 2
  device: auto
  precision: auto
  cpu_threads: 0
  seed: 0
  resume: true
  overwrite: false
  max_skipped_updates: 100
  allow_oversubscribe: false
eval:
  interval: 500
  episodes: 32
  max_episode_steps: 27000
logging:
  wandb: disabled
  wandb_project: unizero-mt
  progress_interval_s: 30.0
