# Single-task Qbert: minimal action set (the paper's single-task baseline).
name: Qbert
games: [Qbert]
full_action_space: false
