# Single-task Kangaroo: minimal action set (the paper's single-task baseline).
name: Kangaroo
games: [Kangaroo]
full_action_space: false
