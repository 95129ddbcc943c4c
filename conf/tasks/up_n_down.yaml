# Single-task UpNDown: minimal action set (the paper's single-task baseline).
name: UpNDown
games: [UpNDown]
full_action_space: false
