# Single-task DMControl finger-spin: observation dim 9, action dim 2.
defaults:
  - /protocol/dmc  # the paper's 500k env steps per task
name: finger_spin
games: [finger_spin]
