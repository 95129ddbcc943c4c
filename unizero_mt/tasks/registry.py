"""Games, their reference scores, and the task suites.

Atari scores are the paper's Atari-100k table ("Random" and "Human" columns).

MinAtar games (a cheap 10x10 benchmark for learning checks on a CPU) have no human reference and no
published per-game reference score that could be confirmed: the MinAtar README shows the DQN and
actor-critic baselines of the MinAtar paper (Young & Tian 2019, arXiv:1903.03176) only as plots.
Their human-normalized score is NaN; analysis uses the random-normalized return
(score - random) / random instead. The random score is measured on the agents' own evaluation protocol
(``python -m unizero_mt.tasks.random_scores --episodes 10000``: seed 0, minatar 1.0.15; Freeway 1000
episodes, whose 2,500-step episodes make 10,000 slow): uniform actions over the 6 actions of the full
action set the multitask runs act in, no sticky actions (``env.sticky_action_prob=0``), 0..30 no-op
starts, episodes cut at 2,000 steps (only Freeway's reach it). Measured with 95% CIs (mean +/- half-width),
full set / each game's minimal set (single-task runs): Breakout 0.740 +/- 0.017 / 0.673 +/- 0.016,
SpaceInvaders 2.282 +/- 0.046 / 3.414 +/- 0.065, Asterix 0.507 +/- 0.017 / 0.493 +/- 0.017, Freeway
0.129 +/- 0.022 / 0.309 +/- 0.034, Seaquest 0.118 +/- 0.008 / 0.118 +/- 0.008. One score per game, the
full set's, normalizes every group.
MinAtar's own `examples/random_play.py` protocol (sticky actions 0.1, no no-op starts), which its
published curves use and the registry used before, gives Breakout 0.530 +/- 0.044 (its README: 0.5 +/-
0.023), SpaceInvaders 2.795 +/- 0.143, Asterix 0.479 +/- 0.052.

DMControl tasks (the paper's 18 proprioceptive tasks, continuous actions) report raw returns:
every suite reward lies in [0, 1] per frame, so a 1,000-frame episode scores 0..``DMC_MAX_RETURN``.
They have no human reference either; their random score is the mean return of 100 episodes of
uniform actions in [-1, 1] (``python -m unizero_mt.bench dmc --random-scores``, dm-control 1.0.52).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class GameInfo:
    name: str  # CamelCase, as in `ALE/<name>-v5`; DMControl tasks are domain_task
    ale_id: str  # snake_case ROM name (ale_py's vector env), MinAtar game name, or dm_control "domain-task"
    random_score: float
    human_score: float | None  # None: no human reference (MinAtar, DMControl)
    kind: str = "atari"  # "atari" | "minatar" | "dmc" | "visual_match"


@dataclass(frozen=True)
class DmcTask:
    """A dm_control suite task with proprioceptive observations flattened to ``obs_dim`` floats."""

    domain: str
    task: str
    obs_dim: int  # sum of the sizes of the observation spec's arrays
    action_dim: int  # every suite action spec is bounded by [-1, 1]
    random_score: float


def _game(name: str, ale_id: str, random_score: float, human_score: float) -> GameInfo:
    return GameInfo(name, ale_id, random_score, human_score)


def _minatar(name: str, game: str, random_score: float) -> GameInfo:
    return GameInfo(name, game, random_score, None, kind="minatar")


VISUAL_MATCH_RANDOM_SUCCESS = 0.053
DMC_MAX_RETURN = 1000.0  # 1,000 frames of reward in [0, 1]: DMC scores are raw returns in [0, 1000]

# The paper's 18 DMControl tasks, named domain_task (e.g. cartpole_swingup): observation and action sizes,
# then the measured random score (100 episodes, see the module docstring).
DMC_TASKS: dict[str, DmcTask] = {f"{t.domain}_{t.task}": t for t in [
    DmcTask("acrobot", "swingup", 6, 1, 1.7),
    DmcTask("cartpole", "balance", 5, 1, 319.6),
    DmcTask("cartpole", "balance_sparse", 5, 1, 39.9),
    DmcTask("cartpole", "swingup", 5, 1, 46.0),
    DmcTask("cartpole", "swingup_sparse", 5, 1, 0.0),
    DmcTask("cheetah", "run", 17, 6, 6.7),
    DmcTask("ball_in_cup", "catch", 8, 2, 63.6),
    DmcTask("finger", "spin", 9, 2, 1.2),
    DmcTask("finger", "turn_easy", 12, 2, 147.8),
    DmcTask("finger", "turn_hard", 12, 2, 62.2),
    DmcTask("hopper", "hop", 15, 4, 0.1),
    DmcTask("hopper", "stand", 15, 4, 1.7),
    DmcTask("pendulum", "swingup", 3, 1, 1.0),
    DmcTask("reacher", "easy", 6, 2, 54.5),
    DmcTask("reacher", "hard", 6, 2, 11.0),
    DmcTask("walker", "run", 24, 6, 25.1),
    DmcTask("walker", "stand", 24, 6, 137.7),
    DmcTask("walker", "walk", 24, 6, 40.1),
]}


def _dmc(name: str) -> GameInfo:
    t = DMC_TASKS[name]
    return GameInfo(name, f"{t.domain}-{t.task}", t.random_score, None, kind="dmc")


GAMES: dict[str, GameInfo] = {g.name: g for g in [
    _game("Alien", "alien", 227.8, 7127.7),
    _game("Amidar", "amidar", 5.8, 1719.5),
    _game("Assault", "assault", 222.4, 742.0),
    _game("Asterix", "asterix", 210.0, 8503.3),
    _game("BankHeist", "bank_heist", 14.2, 753.1),
    _game("BattleZone", "battle_zone", 2360.0, 37187.5),
    _game("Boxing", "boxing", 0.1, 12.1),
    _game("Breakout", "breakout", 1.7, 30.5),
    _game("ChopperCommand", "chopper_command", 811.0, 7387.8),
    _game("CrazyClimber", "crazy_climber", 10780.5, 35829.4),
    _game("DemonAttack", "demon_attack", 152.1, 1971.0),
    _game("Freeway", "freeway", 0.0, 29.6),
    _game("Frostbite", "frostbite", 65.2, 4334.7),
    _game("Gopher", "gopher", 257.6, 2412.5),
    _game("Hero", "hero", 1027.0, 30826.4),
    _game("Jamesbond", "jamesbond", 29.0, 302.8),
    _game("Kangaroo", "kangaroo", 52.0, 3035.0),
    _game("Krull", "krull", 1598.0, 2665.5),
    _game("KungFuMaster", "kung_fu_master", 258.5, 22736.3),
    _game("MsPacman", "ms_pacman", 307.3, 6951.6),
    _game("Pong", "pong", -20.7, 14.6),
    _game("PrivateEye", "private_eye", 24.9, 69571.3),
    _game("Qbert", "qbert", 163.9, 13455.0),
    _game("RoadRunner", "road_runner", 11.5, 7845.0),
    _game("Seaquest", "seaquest", 68.4, 42054.7),
    _game("UpNDown", "up_n_down", 533.4, 11693.2),
    _minatar("MinAtarBreakout", "breakout", 0.740),
    _minatar("MinAtarSpaceInvaders", "space_invaders", 2.282),
    _minatar("MinAtarAsterix", "asterix", 0.507),
    _minatar("MinAtarFreeway", "freeway", 0.129),
    _minatar("MinAtarSeaquest", "seaquest", 0.118),
    *[_dmc(name) for name in DMC_TASKS],
    # VisualMatch (tasks/visual_match.py): the return is the success (0/1); the random score is the measured success
    # rate of uniform random actions, 0.053 (``visual_match.random_policy_success(60, 20000)``; 0.052 at
    # memory_length 1 with seed 1: the distraction phase does not change it).
    GameInfo("VisualMatch", "visual_match", VISUAL_MATCH_RANDOM_SUCCESS, None, kind="visual_match"),
]}

SUITES: dict[str, list[str]] = {
    "atari8": ["Alien", "Boxing", "ChopperCommand", "Hero", "MsPacman", "Pong", "RoadRunner", "Seaquest"],
    "atari26": [name for name, info in GAMES.items() if info.kind == "atari"],
    "minatar": [name for name, info in GAMES.items() if info.kind == "minatar"],
    "dmc18": list(DMC_TASKS),
    "visual_match": ["VisualMatch"],
}
# The MinAtar README's random-policy Breakout return (mean, standard error over 1000 episodes).
MINATAR_README_RANDOM_BREAKOUT = (0.5, 0.023)


class UnknownGameError(ValueError):
    pass


def is_continuous(games: list[str]) -> bool:
    """Whether a suite (one kind only, ``config.validate``) has continuous actions (DMControl)."""
    return bool(games) and all(GAMES[g].kind == "dmc" for g in games)


def human_normalized_score(game: str, score: float | np.ndarray) -> float | np.ndarray:
    """(score - random) / (human - random), with the paper's reference scores; NaN without a human score."""
    if game not in GAMES:
        raise UnknownGameError(f"unknown game {game!r}")
    info = GAMES[game]
    if info.human_score is None:
        return score * np.nan
    return (score - info.random_score) / (info.human_score - info.random_score)


def max_normalized_score(game: str, score: float | np.ndarray) -> float | np.ndarray:
    """return / ``DMC_MAX_RETURN`` for a DMControl task (its raw return in [0, 1000] to [0, 1]); NaN otherwise."""
    if game not in GAMES:
        raise UnknownGameError(f"unknown game {game!r}")
    if GAMES[game].kind != "dmc":
        return score * np.nan
    return score / DMC_MAX_RETURN


def random_normalized_score(game: str, score: float | np.ndarray) -> float | np.ndarray:
    """(score - random) / |random|: the random policy scores 0, twice its return scores 1."""
    if game not in GAMES:
        raise UnknownGameError(f"unknown game {game!r}")
    random = GAMES[game].random_score
    if random == 0:
        raise ValueError(f"{game}: random score is 0, so the random-normalized score is undefined")
    return (score - random) / abs(random)
