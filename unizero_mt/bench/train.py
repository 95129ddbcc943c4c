"""Learner throughput on a balanced multitask minibatch, with the time split of one update.

    python -m unizero_mt.bench train [--updates N] [--json OUT] [--baseline OLD] -- [hydra overrides]

Default: the reference config (2 Atari tasks x 32 windows x H=10 = batch 64, 768-wide 2-layer
transformer, conv encoder with 64 channels); replay filled with random frames. Throughput is
timed first with no stage timer, the split in a second pass (``split_pass_slowdown``). The update
also gets its FLOPs (targets, forward and backward), forward weight bytes, achieved GFLOP/s and
efficiency against the matmul peak measured in the same run, and the share of its time in
matmul, convolution and attention kernels with their own efficiency (one profiled update).
Either world model: ``-- model.kind=muzero`` times MuZero's update (its preset applies).
"""
from __future__ import annotations

import numpy as np
import torch

from unizero_mt.bench.common import (bench_main, call_cost, efficiency, kernel_seconds, matmul_peak, peak_memory_mb,
                                     reset_peak_memory, seconds_for, wall_and_busy_seconds)
from unizero_mt.config import Config
from unizero_mt.data.replay import TaskReplay, sample_balanced
from unizero_mt.model.encoder import FRAME_SHAPE
from unizero_mt.precision import precision_choice
from unizero_mt.profiling import StageTimer, stage
from unizero_mt.run_setup import build_learner, build_model, legal_actions

REFERENCE = ["tasks=atari2", "model=single", "train.task_batch_size=32"]


def filled_replays(num_tasks: int, num_actions: int, rows: int, seed: int) -> list[TaskReplay]:
    rng = np.random.default_rng(seed)
    replays = [TaskReplay(rows * 2, 2, num_actions, k) for k in range(num_tasks)]
    for replay in replays:
        for t in range(rows):
            replay.add_step(rng.integers(0, 255, (2, 3, 64, 64), dtype=np.uint8), rng.integers(0, num_actions, 2),
                            rng.random(2).astype(np.float32), np.zeros(2, np.float32), rng.random(2) < 0.01,
                            np.full((2, num_actions), 1 / num_actions, np.float32), np.zeros(2, np.float32),
                            rng.random(2) < 0.005, rng.integers(0, 255, (2, 3, 64, 64), dtype=np.uint8))
    return replays


def measure_train(cfg: Config, device: torch.device, updates: int, warmup: int) -> dict[str, float]:
    """Updates/s on a balanced minibatch and the per-stage seconds of one update."""
    legal = legal_actions(cfg, device)
    model = build_model(cfg, legal)
    learner = build_learner(model, cfg, legal)
    window = cfg.train.horizon + cfg.train.td_steps
    replays = filled_replays(len(cfg.tasks.games), legal.shape[1], 200, cfg.train.seed)
    rng = np.random.default_rng(0)
    batch = cfg.train.task_batch_size * len(replays)
    print(f"train: {cfg.model.kind.value} {len(replays)} tasks x {cfg.train.task_batch_size} windows x H={cfg.train.horizon}, "
          f"nlayer={cfg.model.nlayer}, D={cfg.model.latent_dim}, channels={cfg.model.encoder_channels}",
          flush=True)
    print(f"precision {precision_choice(device, cfg.train.precision)[1]}", flush=True)
    timer: StageTimer | None = None

    def update() -> None:
        with stage(timer, "sample"):
            windows = sample_balanced(replays, cfg.train.task_batch_size, window, rng)
        learner.update(windows)

    seconds_for(update, warmup, device)
    reset_peak_memory(device)
    elapsed, busy = wall_and_busy_seconds(update, updates, device)  # throughput first, without the split's syncs
    timer = learner.timer = StageTimer(device)
    timed = seconds_for(update, updates, device)
    numbers = {"updates_per_s": updates / elapsed, "samples_per_s": updates * batch / elapsed,
               "seconds_per_update": elapsed / updates, "peak_memory_mb": peak_memory_mb(device),
               "split_pass_slowdown": timed / elapsed}
    numbers.update({f"split_{k}_s": v / updates for k, v in timer.totals.items()})
    timer = learner.timer = None
    numbers["matmul_peak_gflop_per_s"] = matmul_peak(device, learner.bf16)
    numbers.update(efficiency("update", call_cost(update), busy / updates, numbers["matmul_peak_gflop_per_s"],
                              kernel_seconds(update, device)))
    if not model.continuous:  # the encoder's share of the update's FLOPs, for reading them
        frame = torch.zeros(1, *FRAME_SHAPE, dtype=torch.uint8, device=device)
        with torch.no_grad():
            numbers["encoder_mflop_per_frame"] = call_cost(lambda: model.encode(frame)).flops / 1e6
    numbers["busy_seconds_per_update"] = busy / updates
    numbers["ms_per_window"] = 1e3 * elapsed / updates / batch
    numbers["busy_ms_per_window"] = 1e3 * busy / updates / batch
    return numbers


def main() -> None:
    bench_main("train", __doc__, REFERENCE, measure_train, "updates", 3)


if __name__ == "__main__":
    main()
