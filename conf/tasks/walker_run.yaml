# Single-task DMControl walker-run: observation dim 24, action dim 6.
defaults:
  - /protocol/dmc  # the paper's 500k env steps per task
name: walker_run
games: [walker_run]
