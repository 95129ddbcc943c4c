# @package _global_
# The paper's DMControl budget (section 5, appendix A): 500,000 env steps per task, counted as agent
# steps like Atari's (1M frames at action repeat 2). The DMC task files pull it in; experiment presets
# and command-line overrides still win.
train:
  env_steps: 500000
