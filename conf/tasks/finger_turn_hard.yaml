# Single-task DMControl finger-turn_hard: observation dim 12, action dim 2.
defaults:
  - /protocol/dmc  # the paper's 500k env steps per task
name: finger_turn_hard
games: [finger_turn_hard]
