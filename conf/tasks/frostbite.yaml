# Single-task Frostbite: minimal action set (the paper's single-task baseline).
name: Frostbite
games: [Frostbite]
full_action_space: false
