# Single-task KungFuMaster: minimal action set (the paper's single-task baseline).
name: KungFuMaster
games: [KungFuMaster]
full_action_space: false
