"""DMControl env stepping speed (uniform random actions): ``--envs`` envs of one task, and every task
of ``dmc18`` in turn, giving the time of one batched step of the whole suite; ``--random-scores``
reproduces the registry's random scores (100 episodes per task, seed 0)."""
from __future__ import annotations

import argparse
import time

import numpy as np

from unizero_mt.config import EnvConfig
from unizero_mt.tasks.dmc import DmcEnvs
from unizero_mt.tasks.registry import DMC_TASKS, SUITES

RANDOM_SCORE_EPISODES = 100  # the spread is wide (ball_in_cup_catch: std ~200), so 10 misread the mean


def steps_per_second(game: str, num_envs: int, seconds: float) -> float:
    envs = DmcEnvs(game, num_envs, EnvConfig(), seed=0)
    envs.reset()
    rng = np.random.default_rng(0)
    steps, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        envs.step(rng.uniform(-1.0, 1.0, (num_envs, envs.action_dim)))
        steps += num_envs
    rate = steps / (time.perf_counter() - start)
    envs.close()
    return rate


def random_score(game: str) -> tuple[float, float]:
    """Mean and standard error of one episode in each of 100 envs (seeds 0..99) under uniform actions
    from rng seed 0."""
    envs = DmcEnvs(game, RANDOM_SCORE_EPISODES, EnvConfig(), seed=0)
    envs.reset()
    rng = np.random.default_rng(0)
    while True:
        step = envs.step(rng.uniform(-1.0, 1.0, (envs.num_envs, envs.action_dim)))
        if step.episode_end.all():
            envs.close()
            returns = step.episode_return
            return float(returns.mean()), float(returns.std(ddof=1) / np.sqrt(returns.size))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--game", default="cartpole_swingup")
    parser.add_argument("--envs", type=int, default=8)
    parser.add_argument("--seconds", type=float, default=2.0, help="per measurement")
    parser.add_argument("--suite", action="store_true", help="also time every dmc18 task")
    parser.add_argument("--random-scores", action="store_true")
    args = parser.parse_args()
    print(f"action repeat 2, uniform random actions, single process, {args.envs} envs per task")
    print(f"  {args.game}: {steps_per_second(args.game, args.envs, args.seconds):.0f} env-steps/s")
    if args.suite:
        step_time = 0.0
        for game in SUITES["dmc18"]:
            rate = steps_per_second(game, args.envs, args.seconds)
            step_time += args.envs / rate
            print(f"  {game:24s} {rate:7.0f} env-steps/s")
        total = len(SUITES["dmc18"]) * args.envs
        print(f"  dmc18 x {args.envs} envs: {step_time * 1e3:.0f} ms per step of all {total} envs, "
              f"{total / step_time:.0f} env-steps/s")
    if args.random_scores:
        for game in SUITES["dmc18"]:
            mean, sem = random_score(game)
            registry = DMC_TASKS[game].random_score
            print(f"  {game:24s} random {mean:7.1f} +- {sem:5.1f} (registry {registry})", flush=True)


if __name__ == "__main__":
    main()
