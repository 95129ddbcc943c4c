# Single-task RoadRunner: minimal action set (the paper's single-task baseline).
name: RoadRunner
games: [RoadRunner]
full_action_space: false
