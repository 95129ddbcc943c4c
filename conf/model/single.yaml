# Single-task world model of the paper's appendix B.4: 2 layers, 8 heads.
latent_dim: 768
nlayer: 2
nhead: 8
encoder_channels: 64
heads: per_task
