# Single-task DMControl ball_in_cup-catch: observation dim 8, action dim 2.
defaults:
  - /protocol/dmc  # the paper's 500k env steps per task
name: ball_in_cup_catch
games: [ball_in_cup_catch]
