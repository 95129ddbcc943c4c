# Single-task Assault: minimal action set (the paper's single-task baseline).
name: Assault
games: [Assault]
full_action_space: false
