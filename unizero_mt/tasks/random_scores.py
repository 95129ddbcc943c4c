"""Measure MinAtar's random scores on the agents' own evaluation protocol.

    python -m unizero_mt.tasks.random_scores [--episodes 1000] [--seed 0] [--games ...] [--minatar-protocol]

Uniformly random actions in the evaluation envs the agents play in (``tasks.minatar.random_policy_returns``):
the config's sticky actions (``env.sticky_action_prob``, 0 by default) and 0..``env.noop_max`` no-op starts,
episodes cut at ``eval.max_episode_steps`` (the study's 2,000), over the full 6-action set (multitask runs)
and over each game's minimal set (single-task runs). Prints each game's mean with a 95% CI (normal, from the
episodes' standard error). ``--minatar-protocol`` measures MinAtar's own random-play protocol instead
(sticky actions 0.1, no no-op starts, all 6 actions), the one its published curves use.
"""
from __future__ import annotations

import argparse
import math

import numpy as np

from unizero_mt.config import EnvConfig
from unizero_mt.tasks.registry import GAMES

STUDY_MAX_EPISODE_STEPS = 2_000  # eval.max_episode_steps of conf/experiment/minatar_study.yaml
Z95 = 1.96


def mean_ci(returns: np.ndarray) -> tuple[float, float]:
    """The mean and the half-width of its normal 95% CI."""
    return float(returns.mean()), Z95 * float(returns.std(ddof=1)) / math.sqrt(len(returns))


def main(argv: list[str] | None = None) -> None:
    from unizero_mt.tasks.minatar import MINATAR_STICKY_ACTION_PROB, random_policy_returns

    p = argparse.ArgumentParser(prog="python -m unizero_mt.tasks.random_scores", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    minatar = [g for g, info in GAMES.items() if info.kind == "minatar"]
    p.add_argument("--games", nargs="+", default=minatar, choices=minatar)
    p.add_argument("--episodes", type=int, default=1000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--max-episode-steps", type=int, default=STUDY_MAX_EPISODE_STEPS)
    p.add_argument("--minatar-protocol", action="store_true", help="MinAtar's random_play.py protocol instead")
    args = p.parse_args(argv)
    cfg = (EnvConfig(sticky_action_prob=MINATAR_STICKY_ACTION_PROB, noop_max=0) if args.minatar_protocol
           else EnvConfig())
    print(f"random returns, {args.episodes} episodes per game, seed {args.seed}: sticky_action_prob "
          f"{cfg.sticky_action_prob}, 0..{cfg.noop_max} no-op starts, cap {args.max_episode_steps} steps")
    print(f"{'game':<22} {'6 actions (multitask)':>24} {'minimal set (single-task)':>27} {'registry':>9}")
    for game in args.games:
        cells = []
        for full in (True, False):
            mean, half = mean_ci(random_policy_returns(game, args.episodes, cfg, args.max_episode_steps, full,
                                                       seed=args.seed))
            cells.append(f"{mean:.3f} +/- {half:.3f}")
        print(f"{game:<22} {cells[0]:>24} {cells[1]:>27} {GAMES[game].random_score:>9.3f}")


if __name__ == "__main__":
    main()
