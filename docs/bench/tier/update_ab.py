"""One update's busy (CPU) and wall time on random replay, for any suite, in this tree or an older one.

    PYTHONPATH=TREE OMP_NUM_THREADS=1 python docs/bench/tier/update_ab.py N [hydra overrides]

It uses only what the platform had before the research tier (compose, legal_actions, build_model,
new_replay, Learner, sample_balanced), so the same script times the baseline tree: ``bench train``
there cannot fill a DMControl replay. Prints one JSON line: busy and wall seconds per update, mean of N
after 3 warm-up updates.
"""
import json
import sys
import time

import numpy as np
import torch

from unizero_mt.data.replay import sample_balanced
from unizero_mt.hydra_app import compose
from unizero_mt.learn.learner import Learner
from unizero_mt.run_setup import build_model, legal_actions, new_replay


def main() -> None:
    torch.set_num_threads(1)
    n = int(sys.argv[1])
    cfg = compose([*sys.argv[2:], "train.device=cpu"])
    cfg.train.buffer_capacity, cfg.env.num_envs = 400, 2
    legal = legal_actions(cfg, torch.device("cpu"))
    model = build_model(cfg, legal)
    learner = Learner(model, cfg, legal)
    rng = np.random.default_rng(0)
    shape, a = tuple(model.obs_shape), legal.shape[1]
    planes = len(shape) == 3 and shape[1] == 10

    def obs() -> np.ndarray:
        if model.continuous:
            return rng.standard_normal((2, *shape)).astype(np.float32)
        return rng.integers(0, 2 if planes else 256, (2, *shape), dtype=np.uint8)

    replays = [new_replay(cfg, model, legal, k) for k in range(legal.shape[0])]
    for replay in replays:
        width = replay.num_actions
        for _ in range(200):
            extra = ({"action_vectors": rng.uniform(-1, 1, (2, a)).astype(np.float32),
                      "root_actions": rng.uniform(-1, 1, (2, width, a)).astype(np.float32)} if model.continuous else {})
            replay.add_step(obs(), rng.integers(0, a, 2), rng.random(2).astype(np.float32), np.zeros(2, np.float32),
                            rng.random(2) < 0.01, np.full((2, width), 1 / width, np.float32), np.zeros(2, np.float32),
                            rng.random(2) < 0.005, obs(), **extra)
    window = cfg.train.horizon + cfg.train.td_steps

    def update() -> None:
        learner.update(sample_balanced(replays, cfg.train.task_batch_size, window, rng))

    for _ in range(3):
        update()
    busy, wall = time.process_time(), time.perf_counter()
    for _ in range(n):
        update()
    print(json.dumps({"busy_s": (time.process_time() - busy) / n, "wall_s": (time.perf_counter() - wall) / n,
                      "overrides": sys.argv[2:]}))


if __name__ == "__main__":
    main()
