# Single-task Breakout: minimal action set (the paper's single-task baseline).
name: Breakout
games: [Breakout]
full_action_space: false
