# Single-task DMControl hopper-stand: observation dim 15, action dim 4.
defaults:
  - /protocol/dmc  # the paper's 500k env steps per task
name: hopper_stand
games: [hopper_stand]
