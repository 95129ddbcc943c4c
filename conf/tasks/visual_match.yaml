# VisualMatch (tasks/visual_match.py): the paper's long-memory grid world. Train it with +experiment=visual_match,
# which sizes the training window and the search context from env.memory_length.
name: visual_match
games: [VisualMatch]
full_action_space: false  # one action set: the four moves
