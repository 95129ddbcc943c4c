# Single-task Hero: minimal action set (the paper's single-task baseline).
name: Hero
games: [Hero]
full_action_space: false
