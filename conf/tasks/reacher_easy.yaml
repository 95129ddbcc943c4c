# Single-task DMControl reacher-easy: observation dim 6, action dim 2.
defaults:
  - /protocol/dmc  # the paper's 500k env steps per task
name: reacher_easy
games: [reacher_easy]
