# DMControl suite dmc18: the paper's 18 proprioceptive tasks (continuous actions, sampled search).
defaults:
  - /protocol/dmc  # the paper's 500k env steps per task
name: dmc18
games:
  - acrobot_swingup
  - cartpole_balance
  - cartpole_balance_sparse
  - cartpole_swingup
  - cartpole_swingup_sparse
  - cheetah_run
  - ball_in_cup_catch
  - finger_spin
  - finger_turn_easy
  - finger_turn_hard
  - hopper_hop
  - hopper_stand
  - pendulum_swingup
  - reacher_easy
  - reacher_hard
  - walker_run
  - walker_stand
  - walker_walk
