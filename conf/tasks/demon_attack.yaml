# Single-task DemonAttack: minimal action set (the paper's single-task baseline).
name: DemonAttack
games: [DemonAttack]
full_action_space: false
