# Single-task DMControl acrobot-swingup: observation dim 6, action dim 1.
defaults:
  - /protocol/dmc  # the paper's 500k env steps per task
name: acrobot_swingup
games: [acrobot_swingup]
