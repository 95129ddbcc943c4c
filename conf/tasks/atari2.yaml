# Two-game suite for quick multitask checks on small machines.
name: atari2
games: [Pong, Boxing]
full_action_space: true
