# Single-task DMControl cheetah-run: observation dim 17, action dim 6.
defaults:
  - /protocol/dmc  # the paper's 500k env steps per task
name: cheetah_run
games: [cheetah_run]
