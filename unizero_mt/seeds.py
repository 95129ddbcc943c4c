"""Where each random stream of a run starts: the offsets that keep ranks, tasks and phases apart, in one place.

The values are part of every run's results: changing one changes what a seed gives, and a resumed run
continues bit for bit only because it derives the same seeds again.
"""
from __future__ import annotations

RANK_STRIDE = 7919  # a prime: ranks' seeds stay apart from the per-task and per-env offsets below
TASK_STRIDE = 1_000  # between the envs of an actor's tasks; a task's envs take seed + 0 .. num_envs - 1
EVAL_OFFSET = 10**6  # the evaluation envs, clear of any training envs' seeds


def rank_seed(base: int, rank: int) -> int:
    """This process's seed (``train.seed`` on rank 0): its minibatch, search and env streams start from it."""
    return base + RANK_STRIDE * rank


def collect_seed(seed: int, env_steps: int) -> int:
    """The training envs' seed at a start after ``env_steps`` per task: a resumed run meets new episodes."""
    return seed + env_steps


def eval_seed(seed: int) -> int:
    """The evaluation envs' seed."""
    return seed + EVAL_OFFSET


def task_env_seed(seed: int, task: int) -> int:
    """The seed of an actor's envs for global task id ``task``."""
    return seed + TASK_STRIDE * task
