# Single-task MsPacman: minimal action set (the paper's single-task baseline).
name: MsPacman
games: [MsPacman]
full_action_space: false
