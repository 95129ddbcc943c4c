# Single-task DMControl cartpole-balance_sparse: observation dim 5, action dim 1.
defaults:
  - /protocol/dmc  # the paper's 500k env steps per task
name: cartpole_balance_sparse
games: [cartpole_balance_sparse]
