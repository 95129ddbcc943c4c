"""One constructor for every game's batched envs, whatever benchmark it comes from."""
from __future__ import annotations

from unizero_mt.config import EnvConfig
from unizero_mt.tasks.atari import FULL_ACTION_SPACE, AtariEnvs, make_single_env
from unizero_mt.tasks.minatar import NUM_ACTIONS as MINATAR_ACTIONS
from unizero_mt.tasks.minatar import MinAtarEnvs
from unizero_mt.tasks.registry import GAMES


def make_envs(game: str, num_envs: int, cfg: EnvConfig, *, full_action_space: bool, training: bool, seed: int):
    """``AtariEnvs``, ``MinAtarEnvs``, ``VisualMatchEnvs`` or ``DmcEnvs`` (same methods: reset, send/recv/step ->
    EnvStep, close).

    DMControl envs take continuous actions [N, action_dim] and have no action set or lives.
    """
    kind = GAMES[game].kind
    if kind == "visual_match":
        from unizero_mt.tasks.visual_match import VisualMatchEnvs

        return VisualMatchEnvs(num_envs, cfg.memory_length, seed=seed, game=game)
    if kind == "dmc":
        from unizero_mt.tasks.dmc import DmcEnvs

        return DmcEnvs(game, num_envs, cfg, seed=seed)
    cls = MinAtarEnvs if kind == "minatar" else AtariEnvs
    return cls(game, num_envs, cfg, full_action_space=full_action_space, training=training, seed=seed)


def action_count(game: str, cfg: EnvConfig, full_action_space: bool) -> int:
    if GAMES[game].kind == "dmc":
        raise ValueError(f"{game} has continuous actions: its size is DMC_TASKS[{game!r}].action_dim")
    if GAMES[game].kind == "visual_match":
        from unizero_mt.tasks.visual_match import NUM_ACTIONS

        return NUM_ACTIONS  # one action set: the four moves
    if GAMES[game].kind == "minatar":
        if full_action_space:
            return MINATAR_ACTIONS
        from minatar import Environment

        return len(Environment(GAMES[game].ale_id, sticky_action_prob=0.0).minimal_action_set())
    if full_action_space:
        return FULL_ACTION_SPACE
    env = make_single_env(game, cfg, full_action_space=False)
    count = int(env.action_space.n)
    env.close()
    return count
