# Single-task DMControl hopper-hop: observation dim 15, action dim 4.
defaults:
  - /protocol/dmc  # the paper's 500k env steps per task
name: hopper_hop
games: [hopper_hop]
