# Single-task BankHeist: minimal action set (the paper's single-task baseline).
name: BankHeist
games: [BankHeist]
full_action_space: false
