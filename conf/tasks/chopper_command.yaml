# Single-task ChopperCommand: minimal action set (the paper's single-task baseline).
name: ChopperCommand
games: [ChopperCommand]
full_action_space: false
