"""Learner throughput on a balanced multitask minibatch, with the time split of one update.

    python -m unizero_mt.bench train [--updates N] [--json OUT] [--baseline OLD] -- [hydra overrides]

Default: the reference config (2 Atari tasks x 32 windows x H=10 = batch 64, 768-wide 2-layer
transformer, conv encoder with 64 channels); replay filled with random frames. Throughput is
timed first with no stage timer, the split in a second pass (``split_pass_slowdown``): ``split_<stage>_s``
for ``SPLIT``'s stages, ``split_other_s`` the rest, adding up to that pass's ``split_update_s``. The update
also gets its FLOPs (targets, forward and backward), forward weight bytes, achieved GFLOP/s and
efficiency against the matmul peak measured in the same run, and the share of its time in
matmul, convolution and attention kernels with their own efficiency (one profiled update).
Either world model: ``-- model.kind=muzero`` times MuZero's update (its preset applies).
"""
from __future__ import annotations

import copy

import numpy as np
import torch

from unizero_mt.bench.common import (bench_main, call_cost, efficiency, kernel_seconds, matmul_peak, peak_memory_mb,
                                     reset_peak_memory, seconds_for, wall_and_busy_seconds)
from unizero_mt.config import Config
from unizero_mt.data.replay import TaskReplay, sample_balanced
from unizero_mt.model.representation import ObsKind, ObsSpec
from unizero_mt.model.task_model import TaskModel
from unizero_mt.precision import precision_choice
from unizero_mt.profiling import StageTimer, stage
from unizero_mt.run_setup import build_learner, build_model, legal_actions, new_replay

REFERENCE = ["tasks=atari2", "model=single", "train.task_batch_size=32"]
# The update's stages in order: the target pass (target model: encoder, transformer, value head), the online
# model's forward by part, the loss, backward, then the optimizer (gradient clip, host read, AdamW) and EMA.
# MuZero's forward is its root encoder, the unroll (dynamics: g and f) and the SSL projection (heads).
SPLIT = ("sample", "to_device", "targets", "encoder", "transformer", "dynamics", "heads", "loss", "backward",
         "optimizer", "ema")


def random_obs(spec: ObsSpec, n: int, rng: np.random.Generator) -> np.ndarray:
    """[n, *shape] observations of the suite's kind: random frames, 0/1 planes, normal vectors (0 where padded:
    the masks zero them anyway)."""
    if spec.kind is ObsKind.vectors:
        return rng.standard_normal((n, *spec.shape)).astype(np.float32)
    return rng.integers(0, 256 if spec.kind is ObsKind.frames else 2, (n, *spec.shape), dtype=np.uint8)


def filled_replays(cfg: Config, model: TaskModel, legal: torch.Tensor, rows: int, seed: int) -> list[TaskReplay]:
    """Each task's replay (two env slots) holding ``rows`` random steps per slot."""
    rng = np.random.default_rng(seed)
    slots = 2
    cfg = copy.deepcopy(cfg)
    cfg.train.buffer_capacity, cfg.env.num_envs = rows * slots, slots
    replays = [new_replay(cfg, model, legal, k) for k in range(legal.shape[0])]
    width, a = replays[0].num_actions, legal.shape[1]
    for replay in replays:
        for _ in range(rows):
            vectors = rng.uniform(-1, 1, (slots, a)).astype(np.float32) if model.continuous else None
            samples = rng.uniform(-1, 1, (slots, width, a)).astype(np.float32) if model.continuous else None
            replay.add_step(random_obs(model.obs, slots, rng), rng.integers(0, a, slots),
                            rng.random(slots).astype(np.float32), np.zeros(slots, np.float32),
                            rng.random(slots) < 0.01, np.full((slots, width), 1 / width, np.float32),
                            np.zeros(slots, np.float32), rng.random(slots) < 0.005,
                            random_obs(model.obs, slots, rng), action_vectors=vectors, root_actions=samples)
    return replays


def measure_train(cfg: Config, device: torch.device, updates: int, warmup: int) -> dict[str, float]:
    """Updates/s on a balanced minibatch and the per-stage seconds of one update."""
    legal = legal_actions(cfg, device)
    model = build_model(cfg, legal)
    learner = build_learner(model, cfg, legal)
    window = cfg.train.horizon + cfg.train.td_steps
    replays = filled_replays(cfg, model, legal, 200, cfg.train.seed)
    rng = np.random.default_rng(0)
    batch = cfg.train.task_batch_size * len(replays)
    print(f"train: {cfg.model.kind.value}, {len(replays)} tasks x {cfg.train.task_batch_size} windows x "
          f"H={cfg.train.horizon}, "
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
    timer = StageTimer(device)
    learner.install_timer(timer)
    timed = seconds_for(update, updates, device)
    numbers = {"updates_per_s": updates / elapsed, "samples_per_s": updates * batch / elapsed,
               "seconds_per_update": elapsed / updates, "peak_memory_mb": peak_memory_mb(device),
               "split_pass_slowdown": timed / elapsed}
    split = {f"split_{k}_s": timer.totals.get(k, 0.0) / updates for k in SPLIT}
    split["split_other_s"] = timed / updates - sum(split.values())  # between stages: not attributed
    numbers.update(split)
    numbers["split_update_s"] = timed / updates
    timer = None
    learner.install_timer(None)
    numbers["matmul_peak_gflop_per_s"] = matmul_peak(device, learner.bf16)
    numbers.update(efficiency("update", call_cost(update), busy / updates, numbers["matmul_peak_gflop_per_s"],
                              kernel_seconds(update, device)))
    obs = model.obs.zeros(1).to(device)  # the encoder's share of the update's FLOPs, for reading them
    task0 = torch.zeros(1, dtype=torch.long, device=device)
    with torch.no_grad():
        numbers["encoder_mflop_per_frame"] = call_cost(lambda: model.encode(obs, task0)).flops / 1e6
    numbers.update(health_cost(cfg, learner, replays, device, elapsed / updates))
    numbers["busy_seconds_per_update"] = busy / updates
    numbers["ms_per_window"] = 1e3 * elapsed / updates / batch
    numbers["busy_ms_per_window"] = 1e3 * busy / updates / batch
    return numbers


def health_cost(cfg: Config, learner, replays: list[TaskReplay], device: torch.device,
                update_s: float) -> dict[str, float]:
    """The health signals' seconds: the probe after every update phase (``health_probe_s``), the costlier
    signals every train.health.interval updates (``health_interval_s``), and both as a share of the updates
    they go with (``health_share``: a phase has replay_ratio x collect_steps_per_iter x num_envs updates)."""
    from unizero_mt.health import HealthChecks

    tc = cfg.train
    checks = HealthChecks(cfg, tc.seed, list(cfg.tasks.games), list(range(len(replays))))
    interval, repeats = tc.health.interval, 3
    results = [learner.update(sample_balanced(replays, tc.task_batch_size, tc.horizon + tc.td_steps,
                                              np.random.default_rng(1)))]
    probe = seconds_for(lambda: checks.after_phase(learner, learner.model, replays, results, learner.updates),
                        repeats, device) / repeats
    with_interval = seconds_for(lambda: checks.after_phase(learner, learner.model, replays, results,
                                                            learner.updates - interval), repeats, device) / repeats
    phase_updates = max(tc.replay_ratio * tc.collect_steps_per_iter * cfg.env.num_envs, 1.0)
    share = (probe / phase_updates + max(with_interval - probe, 0.0) / interval) / update_s
    return {"health_probe_s": probe, "health_interval_s": with_interval, "health_share": share}


def main() -> None:
    bench_main("train", __doc__, REFERENCE, measure_train, "updates", 3)


if __name__ == "__main__":
    main()
