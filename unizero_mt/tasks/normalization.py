"""How a suite's returns become comparable scores: one rule for the training log, run.json and analysis.

A suite is normalized one way (``suite_normalization``): human-normalized, (score - random) / (human - random),
where every game has a human reference (Atari); return / 1000 where every game is a DMControl task (raw
returns in [0, 1000], no human reference); random-normalized, (score - random) / |random|, otherwise (MinAtar,
VisualMatch, a suite that mixes Atari and MinAtar games).
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Callable

import numpy as np

from unizero_mt.tasks.registry import (
    DMC_MAX_RETURN,
    GAMES,
    human_normalized_score,
    max_normalized_score,
    random_normalized_score,
)

Score = float | np.ndarray


def _random_or_nan(game: str, score: Score) -> Score:
    """``random_normalized_score``; NaN where it is undefined (a random score of 0, e.g. Atari Freeway)."""
    return score * np.nan if GAMES[game].random_score == 0 else random_normalized_score(game, score)


@dataclass(frozen=True)
class Normalization:
    """One way of making returns comparable: its formula, and where analysis keeps its scores."""

    name: str  # "human" | "max_return" | "random"
    label: str  # what the training log prints before its mean and median
    column: str  # score column of analysis' tidy eval rows: normalized_score | max_normalized | random_normalized
    formula: str  # printed with every table and curve
    score: Callable[[str, Score], Score]  # (game, return) -> score; NaN where the game has none


HUMAN = Normalization("human", "human-normalized", "normalized_score",
                      "human-normalized: (score - random) / (human - random)", human_normalized_score)
MAX_RETURN = Normalization("max_return", "return/1000", "max_normalized",
                           f"return / {DMC_MAX_RETURN:.0f} (DMControl raw returns, no human reference)",
                           max_normalized_score)
RANDOM = Normalization("random", "random-normalized", "random_normalized",
                       "random-normalized: (score - random) / |random|", _random_or_nan)
NORMALIZATIONS: dict[str, Normalization] = {n.column: n for n in (HUMAN, MAX_RETURN, RANDOM)}


def suite_normalization(games: Sequence[str]) -> Normalization:
    """HUMAN where every game has a human reference, MAX_RETURN where every game is a DMControl task, RANDOM
    otherwise; an unknown game is a ValueError naming it."""
    unknown = sorted(set(games) - set(GAMES))
    if unknown:
        raise ValueError(f"unknown game(s) {', '.join(map(str, unknown))}; known: {', '.join(GAMES)}")
    if all(GAMES[g].human_score is not None for g in games):
        return HUMAN
    if all(GAMES[g].kind == "dmc" for g in games):
        return MAX_RETURN
    return RANDOM
