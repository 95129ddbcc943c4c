# Single-task PrivateEye: minimal action set (the paper's single-task baseline).
name: PrivateEye
games: [PrivateEye]
full_action_space: false
