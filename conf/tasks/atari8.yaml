# Atari suite atari8: one model, per-task heads, 18 actions for every game.
name: atari8
games:
  - Alien
  - Boxing
  - ChopperCommand
  - Hero
  - MsPacman
  - Pong
  - RoadRunner
  - Seaquest
full_action_space: true
