# Single-task Alien: minimal action set (the paper's single-task baseline).
name: Alien
games: [Alien]
full_action_space: false
