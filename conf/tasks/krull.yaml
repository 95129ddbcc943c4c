# Single-task Krull: minimal action set (the paper's single-task baseline).
name: Krull
games: [Krull]
full_action_space: false
