# Two MinAtar games for the CPU learning check (docs/learning.md).
name: minatar2
games: [MinAtarBreakout, MinAtarSpaceInvaders]
full_action_space: true
