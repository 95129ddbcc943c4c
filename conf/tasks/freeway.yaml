# Single-task Freeway: minimal action set (the paper's single-task baseline).
name: Freeway
games: [Freeway]
full_action_space: false
