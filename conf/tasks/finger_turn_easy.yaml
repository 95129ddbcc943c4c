# Single-task DMControl finger-turn_easy: observation dim 12, action dim 2.
defaults:
  - /protocol/dmc  # the paper's 500k env steps per task
name: finger_turn_easy
games: [finger_turn_easy]
