# Single-task DMControl cartpole-swingup: observation dim 5, action dim 1.
defaults:
  - /protocol/dmc  # the paper's 500k env steps per task
name: cartpole_swingup
games: [cartpole_swingup]
