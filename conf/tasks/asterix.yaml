# Single-task Asterix: minimal action set (the paper's single-task baseline).
name: Asterix
games: [Asterix]
full_action_space: false
