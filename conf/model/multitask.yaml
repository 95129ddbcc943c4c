# Multitask world model of the paper's section 4.3: shared encoder + 12-layer transformer, per-task heads.
latent_dim: 768
nlayer: 12
nhead: 12
encoder_channels: 256
heads: per_task
