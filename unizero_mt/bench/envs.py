"""Environment stepping speed: one env vs a batch, for each backend (random actions)."""
from __future__ import annotations

import argparse
import time

import numpy as np

from unizero_mt.config import EnvBackend, EnvConfig
from unizero_mt.tasks.atari import AtariEnvs


def steps_per_second(game: str, num_envs: int, backend: EnvBackend, seconds: float, threads: int) -> float:
    cfg = EnvConfig(backend=backend, num_threads=threads)
    envs = AtariEnvs(game, num_envs, cfg, full_action_space=True, training=True, seed=0)
    envs.reset()
    rng = np.random.default_rng(0)
    steps, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        envs.step(rng.integers(0, envs.num_actions, num_envs))
        steps += num_envs
    rate = steps / (time.perf_counter() - start)
    envs.close()
    return rate


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--game", default="Pong")
    parser.add_argument("--seconds", type=float, default=5.0)
    parser.add_argument("--threads", type=int, default=1, help="ALE threads (ale_vector backend)")
    args = parser.parse_args()
    print(f"{args.game}, 64x64 RGB, frame skip 4, random actions, single process")
    for backend in EnvBackend:
        for num_envs in (1, 8):
            rate = steps_per_second(args.game, num_envs, backend, args.seconds, args.threads)
            print(f"  {backend.value:10s} envs={num_envs}: {rate:8.0f} env-steps/s")


if __name__ == "__main__":
    main()
