# Single-task DMControl walker-walk: observation dim 24, action dim 6.
defaults:
  - /protocol/dmc  # the paper's 500k env steps per task
name: walker_walk
games: [walker_walk]
