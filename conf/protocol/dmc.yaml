# @package _global_
# The paper's DMControl protocol (section 5, appendix A, and the hyperparameter table of appendix B.4):
# 500,000 env steps per task, counted as agent steps like Atari's (1M frames at action repeat 2);
# reward, policy and value loss coefficients 0.1 (Atari: 1, 1, 0.5); no buffer reanalyze (Atari: 1/50).
# The DMC task files pull it in; experiment presets and command-line overrides still win.
train:
  env_steps: 500000
  reward_coef: 0.1
  policy_coef: 0.1
  value_coef: 0.1
  reanalyze_freq: 0.0
