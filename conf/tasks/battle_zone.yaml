# Single-task BattleZone: minimal action set (the paper's single-task baseline).
name: BattleZone
games: [BattleZone]
full_action_space: false
