# Single-task Gopher: minimal action set (the paper's single-task baseline).
name: Gopher
games: [Gopher]
full_action_space: false
