# Single-task CrazyClimber: minimal action set (the paper's single-task baseline).
name: CrazyClimber
games: [CrazyClimber]
full_action_space: false
