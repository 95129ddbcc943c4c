"""LightZero 0.2.0 UniZero's learn step at the reference config, on a synthesized batch.

    python lightzero_learn.py     (in an environment with LightZero 0.2.0; see README.md)

Times ``policy.learn_mode.forward`` (forward, backward, AdamW, target update) on 64 windows x 10
unroll steps of random 64x64 frames with uniform policy targets; fp32 on the CPU, one thread. The
part of LightZero's update that happens in its buffer's ``sample`` (target-model inference for the
value targets) is not included, so this is a lower bound on its update time.
"""
import runpy
import sys
import time
from pathlib import Path

import numpy as np

sys.argv = [sys.argv[0], "16"]
policy = runpy.run_path(str(Path(__file__).with_name("lightzero_collect.py")), run_name="policy")["policy"]
BATCH, UNROLL, ACTIONS = 64, 10, 18


def batch(rng: np.random.Generator, train_iter: int) -> list:
    """[current_batch, target_batch, train_iter] in the layout of LightZero's UniZero game buffer."""
    obs = rng.random((BATCH, (UNROLL + 1) * 3, 64, 64), dtype=np.float32)
    actions = rng.integers(0, ACTIONS, (BATCH, UNROLL))
    current = [obs, actions, actions, np.ones((BATCH, UNROLL + 1), np.float32), np.arange(BATCH),
               np.ones(BATCH, np.float32), np.zeros(BATCH), np.tile(np.arange(UNROLL), (BATCH, 1))]
    target = [rng.random((BATCH, UNROLL + 1), dtype=np.float32), rng.random((BATCH, UNROLL + 1), dtype=np.float32),
              np.full((BATCH, UNROLL + 1, ACTIONS), 1 / ACTIONS, np.float32)]
    return [current, target, train_iter]


rng = np.random.default_rng(0)
policy.learn_mode.forward(batch(rng, 0))
times = []
for it in range(1, 3):
    data = batch(rng, it)
    wall, busy = time.perf_counter(), time.process_time()
    policy.learn_mode.forward(data)
    times.append((time.perf_counter() - wall, time.process_time() - busy))
wall, busy = np.mean(times, axis=0)
print(f"lightzero learn step, batch {BATCH} x {UNROLL}: {wall:.2f} s wall, {busy:.2f} s busy per update", flush=True)
