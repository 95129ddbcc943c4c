# Single-task Seaquest: minimal action set (the paper's single-task baseline).
name: Seaquest
games: [Seaquest]
full_action_space: false
