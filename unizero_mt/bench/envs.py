"""Environment stepping speed (random actions): one env vs a batch per backend, and several tasks'
batches stepped one after another vs all at once (``send`` to every task, then ``recv``)."""
from __future__ import annotations

import argparse
import time

import numpy as np

from unizero_mt.config import EnvBackend, EnvConfig
from unizero_mt.tasks.atari import AtariEnvs
from unizero_mt.tasks.registry import SUITES


def steps_per_second(games: list[str], num_envs: int, backend: EnvBackend, seconds: float, threads: int,
                     concurrent: bool) -> float:
    """Env steps/s over all games' envs; ``concurrent`` sends every game's actions before receiving."""
    cfg = EnvConfig(backend=backend, num_threads=threads)
    envs = [AtariEnvs(game, num_envs, cfg, full_action_space=True, training=True, seed=k)
            for k, game in enumerate(games)]
    for e in envs:
        e.reset()
    rng = np.random.default_rng(0)
    steps, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        actions = rng.integers(0, 18, (len(envs), num_envs))
        if concurrent:
            for e, a in zip(envs, actions):
                e.send(a)
            for e in envs:
                e.recv()
        else:
            for e, a in zip(envs, actions):
                e.step(a)
        steps += num_envs * len(envs)
    rate = steps / (time.perf_counter() - start)
    for e in envs:
        e.close()
    return rate


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--game", default="Pong")
    parser.add_argument("--tasks", type=int, default=2, help="games (from atari8) for the multi-task comparison")
    parser.add_argument("--seconds", type=float, default=5.0)
    parser.add_argument("--threads", type=int, default=1, help="ALE threads per vector env (ale_vector backend)")
    args = parser.parse_args()
    print(f"64x64 RGB, frame skip 4, random actions, single process, {args.threads} ALE thread(s) per vector env")
    for backend in EnvBackend:
        for num_envs in (1, 8):
            rate = steps_per_second([args.game], num_envs, backend, args.seconds, args.threads, concurrent=False)
            print(f"  {args.game} {backend.value:10s} envs={num_envs}: {rate:8.0f} env-steps/s")
    games = list(SUITES["atari8"][:args.tasks])
    rates = {mode: steps_per_second(games, 8, EnvBackend.ale_vector, args.seconds, args.threads, mode == "concurrent")
             for mode in ("one_after_another", "concurrent")}
    print(f"  {len(games)} tasks x 8 envs (ale_vector): one after another {rates['one_after_another']:.0f}, "
          f"all at once {rates['concurrent']:.0f} env-steps/s "
          f"({rates['concurrent'] / rates['one_after_another']:.2f}x)")


if __name__ == "__main__":
    main()
