# Single-task Pong: minimal action set (the paper's single-task baseline).
name: Pong
games: [Pong]
full_action_space: false
