# MinAtar (10x10 Atari-like games drawn as 64x64 frames): a real benchmark small enough to learn on a CPU.
name: minatar
games: [MinAtarBreakout, MinAtarSpaceInvaders, MinAtarAsterix, MinAtarFreeway, MinAtarSeaquest]
full_action_space: true
