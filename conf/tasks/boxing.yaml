# Single-task Boxing: minimal action set (the paper's single-task baseline).
name: Boxing
games: [Boxing]
full_action_space: false
