# Three cheap DMControl tasks for the CPU learning check (docs/learning.md): obs 5/6/8, actions 1/2/2.
defaults:
  - /protocol/dmc  # the paper's 500k env steps per task
name: dmc3
games: [cartpole_swingup, reacher_easy, ball_in_cup_catch]
