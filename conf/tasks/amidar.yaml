# Single-task Amidar: minimal action set (the paper's single-task baseline).
name: Amidar
games: [Amidar]
full_action_space: false
