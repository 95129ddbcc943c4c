# Single-task Jamesbond: minimal action set (the paper's single-task baseline).
name: Jamesbond
games: [Jamesbond]
full_action_space: false
