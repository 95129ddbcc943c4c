"""End-to-end collection throughput on real Atari envs, with the time split of an env step.

    python -m unizero_mt.bench collect [--steps N] [--json OUT] [--baseline OLD] -- [hydra overrides]

Default: the reference config (2 Atari tasks x 8 envs, 50 simulations, 768-wide 2-layer
transformer, conv encoder with 64 channels). "search_tree" is the search minus its model calls.
Throughput is timed first with no stage timer; the split comes from a second pass whose timer
synchronizes the device around every stage (``split_pass_slowdown`` is its extra cost).
The recurrent step (one ``session.expand`` for all roots) also gets its FLOPs, weight bytes,
achieved GFLOP/s and efficiency against the matmul peak measured in the same run, and the share of
its time in matmul, convolution and attention kernels with their own efficiency.
"""
from __future__ import annotations

from dataclasses import replace

import torch

from unizero_mt.bench.common import (bench_main, efficiency, matmul_peak, peak_memory_mb, recurrent_step_cost,
                                     reset_peak_memory, seconds_for, wall_and_busy_seconds)
from unizero_mt.collect import Actor, collect_step
from unizero_mt.config import Config
from unizero_mt.precision import precision_choice
from unizero_mt.profiling import StageTimer
from unizero_mt.run_setup import build_model, legal_actions, new_replay

REFERENCE = ["tasks=atari2", "model=single", "env.num_envs=8", "search.num_simulations=50"]


def measure_collect(cfg: Config, device: torch.device, steps: int, warmup: int) -> dict[str, float]:
    """Collection env-steps/s and the per-stage seconds of one batched step."""
    legal = legal_actions(cfg, device)
    model = build_model(cfg, legal).eval()
    actor = Actor(model, cfg, legal, cfg.env.num_envs, training=True, seed=0)
    sized = replace(cfg, train=replace(cfg.train, buffer_capacity=1000 * cfg.env.num_envs))
    replays = [new_replay(sized, model, legal, k) for k in range(len(actor.games))]
    generator = torch.Generator(device=device).manual_seed(0)
    print(f"collect: {len(actor.games)} tasks x {cfg.env.num_envs} envs, {cfg.search.num_simulations} simulations, "
          f"nlayer={cfg.model.nlayer}, D={cfg.model.latent_dim}, channels={cfg.model.encoder_channels}, "
          f"roots={actor.num_slots}", flush=True)
    print(f"precision {precision_choice(device, cfg.train.precision)[1]}", flush=True)

    def step() -> None:
        collect_step(actor, replays, generator)

    seconds_for(step, warmup, device)
    reset_peak_memory(device)
    elapsed, busy = wall_and_busy_seconds(step, steps, device)  # throughput first, without the split's syncs
    timer = StageTimer(device)
    actor.timer = timer
    timed = seconds_for(step, steps, device)
    actor.close()
    split = {k: v / steps for k, v in timer.totals.items()}
    split["search_tree"] = split.pop("search") - split["search_model"]
    split["other"] = timed / steps - sum(split.values())
    numbers = {"env_steps_per_s": steps * actor.num_slots / elapsed, "seconds_per_batched_step": elapsed / steps,
               "peak_memory_mb": peak_memory_mb(device), "split_pass_slowdown": timed / elapsed}
    numbers.update({f"split_{k}_s": v for k, v in split.items()})
    numbers["tree_share_of_search"] = split["search_tree"] / (split["search_tree"] + split["search_model"]
                                                              + split["root_step"])
    sims = cfg.search.num_simulations
    cost, kernel_s = recurrent_step_cost(model, actor.task_ids, cfg.search.infer_context, sims, actor.bf16)
    numbers["matmul_peak_gflop_per_s"] = matmul_peak(device, actor.bf16)
    step_busy = timer.busy["search_model"] / steps / sims
    numbers.update(efficiency("recurrent_step", cost, step_busy, numbers["matmul_peak_gflop_per_s"], kernel_s))
    numbers["recurrent_step_ms"] = 1e3 * split["search_model"] / sims
    numbers["recurrent_step_busy_ms"] = 1e3 * step_busy
    numbers["ms_per_root"] = 1e3 * elapsed / steps / actor.num_slots  # one env step of one env, all included
    numbers["busy_ms_per_root"] = 1e3 * busy / steps / actor.num_slots
    return numbers


def main() -> None:
    bench_main("collect", __doc__, REFERENCE, measure_collect, "steps", 5)


if __name__ == "__main__":
    main()
