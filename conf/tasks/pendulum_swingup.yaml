# Single-task DMControl pendulum-swingup: observation dim 3, action dim 1.
defaults:
  - /protocol/dmc  # the paper's 500k env steps per task
name: pendulum_swingup
games: [pendulum_swingup]
