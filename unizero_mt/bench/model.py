"""World-model benchmark: training throughput, search-step latency, parameter counts, peak memory.

    python -m unizero_mt.bench model [--device cpu|cuda] [--nlayer 2 12] [--batch N] [--compile] [--quick]
                                     [--json OUT] [--baseline OLD]

Training is one forward + backward of the online model over ``batch`` sequences of H steps
(``tasks`` tasks, equal shares). The recurrent step is ``session.expand`` over ``roots`` roots
(one node each per call) while a random tree of ``sims`` simulations grows under a full context.
Both get their FLOPs, weight bytes, achieved GFLOP/s and efficiency against the matmul peak
measured in the same run (same dtype, same threads), and the share of their time spent in matmul,
convolution and attention kernels (``bench.common.kernel_seconds``) with those kernels' own
efficiency. Times are busy time (``profiling.busy_time``: CPU time on a CPU, wall time on a GPU).
On a CPU in fp32 the recurrent step is also timed without the transformer's packed weights
(``model/packed_linear.py``), alternating with the packed runs.

``--kind unizero muzero`` times both world models at the same width in one run. MuZero's training
step is its unroll of H steps from the first frame (forward + backward, with the SSL projection
and the no-gradient encoding of the H next frames it is compared with); its recurrent step is g then
f on the roots' latents, with no context (its keys carry the prefix ``muzero_``).
"""
from __future__ import annotations

import argparse
import sys
from dataclasses import asdict
from functools import partial
from typing import Any, Callable

import torch

from unizero_mt.bench.common import (OpCounter, add_common_args, call_cost, efficiency, kernel_seconds, machine_line,
                                     matmul_peak, peak_memory_mb, report, reset_peak_memory, seconds_for, setup, sync,
                                     wall_and_busy_seconds)
from unizero_mt.bench.search import random_tree
from unizero_mt.config import ModelConfig
from unizero_mt.learn.muzero_learner import ssl_loss
from unizero_mt.model import Context, WorldModel
from unizero_mt.model.muzero.model import MuZeroModel
from unizero_mt.model.packed_linear import MKL_PACKED, use_packed_weights
from unizero_mt.model.sessions import open_search
from unizero_mt.model.task_model import TaskModel
from unizero_mt.precision import autocast, precision_choice
from unizero_mt.profiling import busy_time

NUM_ACTIONS = 18
PARAM_LAYERS = (2, 4, 8, 12)


def _timed(fn: Callable[[], Any], device: torch.device, warmup: int, iters: int) -> float:
    """Mean busy seconds per call after ``warmup`` untimed calls."""
    seconds_for(fn, warmup, device)
    return wall_and_busy_seconds(fn, iters, device)[1] / iters


def build(kind: str, cfg: ModelConfig, tasks: int, horizon: int) -> TaskModel:
    if kind == "muzero":
        return MuZeroModel(cfg, tasks, NUM_ACTIONS)
    return WorldModel(cfg, tasks, NUM_ACTIONS, horizon)


def training_loss(model: TaskModel, frames: torch.Tensor, actions: torch.Tensor, tasks: torch.Tensor) -> torch.Tensor:
    """A loss over everything a training forward computes (its value does not matter, its cost does)."""
    if isinstance(model, MuZeroModel):
        groups = model.task_groups(tasks)
        with torch.no_grad():
            target = model.ssl(model.encode(frames[:, 1:]), with_grad=False)
        out = model.unroll(model.encode(frames[:, 0]), actions[:, :-1], tasks, groups)
        return (out.policy.logsumexp(-1).mean() + out.value_logits.logsumexp(-1).mean()
                + out.reward_logits.logsumexp(-1).mean() + ssl_loss(model.ssl(out.next_latents, True), target).mean())
    out = model(frames, actions, tasks)
    return (out.policy_logits.logsumexp(-1).mean() + out.value_logits.logsumexp(-1).mean()
            + out.reward_logits.logsumexp(-1).mean() + out.next_latents.square().mean())


def bench_train(model: TaskModel, args: argparse.Namespace, device: torch.device, amp: Any,
                peak: float) -> dict[str, float]:
    per_task = max(1, args.batch // args.tasks)
    batch = per_task * args.tasks
    steps = args.horizon + (1 if isinstance(model, MuZeroModel) else 0)  # MuZero also encodes o_H (SSL target)
    frames = torch.randint(0, 256, (batch, steps, 3, 64, 64), dtype=torch.uint8, device=device)
    actions = torch.randint(0, NUM_ACTIONS, (batch, steps), device=device)
    tasks = torch.arange(args.tasks, device=device).repeat_interleave(per_task)
    model.train()

    def step() -> None:
        model.zero_grad(set_to_none=True)
        with amp():
            loss = training_loss(model, frames, actions, tasks)
        loss.backward()

    reset_peak_memory(device)
    sec = _timed(step, device, args.warmup, args.iters)
    return {"batch": batch, "horizon": args.horizon, "sec_per_step": sec, "samples_per_s": batch / sec,
            "peak_memory_mb": peak_memory_mb(device),
            **efficiency("train", call_cost(step), sec, peak, kernel_seconds(step, device))}


def bench_search(model: TaskModel, args: argparse.Namespace, device: torch.device, amp: Any,
                 peak: float, use_bf16: bool) -> dict[str, float]:
    roots = args.roots
    capacity = 0 if isinstance(model, MuZeroModel) else args.context
    model.eval()
    compare_packed = device.type == "cpu" and MKL_PACKED and not use_bf16
    frames = torch.randint(0, 256, (roots, 3, 64, 64), dtype=torch.uint8, device=device)
    tasks = torch.arange(roots, device=device) % args.tasks
    context = Context.empty(roots, 0, model.latent_dim, device)
    if capacity:
        with torch.no_grad(), amp():
            latents = model.encode(frames.repeat(capacity, 1, 1, 1)).view(capacity, roots, -1).transpose(0, 1)
        context = Context(latents, torch.randint(0, NUM_ACTIONS, (roots, capacity), device=device),
                          torch.full((roots,), capacity, device=device))
    tree = random_tree(roots, args.sims, NUM_ACTIONS, device)

    def search() -> tuple[float, float]:
        with torch.no_grad(), amp():
            sync(device)
            t0 = busy_time(device)
            session, _, _ = open_search(model, frames, tasks, context, args.sims)
            sync(device)
            t1 = busy_time(device)
            for parent, action, node in tree:
                session.expand(parent, action, node)
            sync(device)
            return t1 - t0, (busy_time(device) - t1) / len(tree)

    reset_peak_memory(device)
    for _ in range(args.warmup):
        search()
    runs, unpacked = [], []
    for _ in range(args.iters):  # alternate, so both see the same machine load
        runs.append(search())
        if compare_packed:
            use_packed_weights(model, False)
            unpacked.append(search()[1])
            use_packed_weights(model, True)
    with torch.no_grad(), amp():
        session, _, _ = open_search(model, frames, tasks, context, args.sims)
        with OpCounter() as counter:
            cost = call_cost(lambda: session.expand(*tree[0]))
        kernel_s = kernel_seconds(lambda: session.expand(*tree[0]), device, calls=10, warmup=1)
    expand_sec = sum(r[1] for r in runs) / len(runs)
    packed = {"expand_unpacked_ms": 1e3 * sum(unpacked) / len(unpacked),
              "packed_speedup": sum(unpacked) / len(unpacked) / expand_sec} if unpacked else {}
    return {"roots": roots, "context": capacity, "sims": args.sims, "expand_kernels": counter.kernels, **packed,
            "root_step_ms": 1e3 * sum(r[0] for r in runs) / len(runs), "expand_ms": 1e3 * expand_sec,
            "peak_memory_mb": peak_memory_mb(device), **efficiency("expand", cost, expand_sec, peak, kernel_s)}


def work_line(numbers: dict[str, float], name: str) -> str:
    line = (f"{numbers[name + '_gflop']:.3g} GFLOP, {numbers[name + '_weight_mb']:.1f} MB weights per call, "
            f"{numbers[name + '_gflop_per_s']:.1f} GFLOP/s = {100 * numbers[name + '_efficiency']:.1f}% of peak")
    if name + "_kernel_share" in numbers:  # absent when the profiler saw no kernel time
        line += (f"; {100 * numbers[name + '_kernel_share']:.0f}% of the time in matmul/conv/attention kernels, "
                 f"which run at {100 * numbers[name + '_kernel_efficiency']:.0f}% of peak")
    return line


def parameter_counts(cfg: ModelConfig, tasks: int, horizon: int, kind: str = "unizero") -> dict[int, dict[str, int]]:
    counts = {}
    for nlayer in PARAM_LAYERS:
        with torch.device("meta"):
            model = build(kind, ModelConfig(**{**asdict(cfg), "nlayer": nlayer}), tasks, horizon)
        counts[nlayer] = model.num_parameters()
    return counts


def main() -> None:
    p = argparse.ArgumentParser(prog=sys.argv[0], description=__doc__.splitlines()[0])
    add_common_args(p)
    p.add_argument("--nlayer", type=int, nargs="+", default=[2, 12])
    p.add_argument("--kind", nargs="+", choices=["unizero", "muzero"], default=["unizero"],
                   help="world models to time, at the same width")
    p.add_argument("--batch", type=int, default=None, help="training sequences (default 256 on GPU, 16 on CPU)")
    p.add_argument("--tasks", type=int, default=8)
    p.add_argument("--horizon", type=int, default=10)
    p.add_argument("--context", type=int, default=4, help="H_infer context steps of each root")
    p.add_argument("--roots", type=int, default=64, help="nodes per recurrent step")
    p.add_argument("--sims", type=int, default=None, help="simulations per search (default 50 on GPU, 10 on CPU)")
    p.add_argument("--amp", choices=["auto", "bf16", "fp32"], default="auto",
                   help="auto: bf16 where it measures faster, as training decides (train.precision)")
    p.add_argument("--compile", action="store_true", help="torch.compile the transformer backbone")
    p.add_argument("--warmup", type=int, default=1)
    p.add_argument("--iters", type=int, default=None, help="timed repetitions (default 10 on GPU, 2 on CPU)")
    p.add_argument("--quick", action="store_true", help="tiny sizes, for a smoke run")
    args = p.parse_args()
    device = setup(args)
    gpu = device.type == "cuda"
    cfg = ModelConfig()
    if args.quick:
        cfg = ModelConfig(latent_dim=64, nhead=4, encoder_channels=16, head_hidden=64, ssl_proj_dim=256, ssl_pred_dim=64)
        args.batch = args.batch or args.tasks
        args.roots = min(args.roots, 8)
    args.batch = args.batch or (256 if gpu else 16)
    args.sims = args.sims or (50 if gpu else 10)
    args.iters = args.iters or (10 if gpu else 2)
    use_bf16, why = precision_choice(device, args.amp)
    amp = partial(autocast, device, use_bf16)
    peak = matmul_peak(device, use_bf16)
    print(f"{machine_line(device)}\nprecision {why}\n{'compiled' if args.compile else 'eager'}, {args.tasks} tasks, "
          f"H={args.horizon}, D={cfg.latent_dim}, channels {cfg.encoder_channels}; "
          f"{'bf16' if use_bf16 else 'fp32'} matmul peak {peak:.1f} GFLOP/s")

    numbers: dict[str, float] = {"matmul_peak_gflop_per_s": peak}
    counts = {}
    for kind in args.kind:
        key = "" if kind == "unizero" else f"{kind}_"  # UniZero's keys as before, for --baseline
        for nlayer in args.nlayer:
            torch.manual_seed(0)
            model = build(kind, ModelConfig(**{**asdict(cfg), "nlayer": nlayer}), args.tasks, args.horizon).to(device)
            if args.compile and isinstance(model, WorldModel):
                model.transformer = torch.compile(model.transformer, dynamic=False)
            name = f"{kind} nlayer {nlayer:2d}"
            tr = bench_train(model, args, device, amp, peak)
            print(f"{name} train fwd+bwd: batch {tr['batch']} x H {tr['horizon']}: "
                  f"{tr['samples_per_s']:8.1f} samples/s ({tr['sec_per_step'] * 1e3:.0f} ms/step), "
                  f"peak {tr['peak_memory_mb']:.0f} MB; {work_line(tr, 'train')}")
            se = bench_search(model, args, device, amp, peak, use_bf16)
            print(f"{name} search: {se['roots']} roots, context {se['context']}: root step "
                  f"{se['root_step_ms']:.1f} ms, expand {se['expand_ms']:.2f} ms/call "
                  f"({se['sims']} sims, {se['expand_kernels']} kernels per call), peak {se['peak_memory_mb']:.0f} MB; "
                  f"{work_line(se, 'expand')}")
            if "packed_speedup" in se:
                print(f"{name} search without packed weights: expand {se['expand_unpacked_ms']:.2f} ms/call; "
                      f"packed weights {se['packed_speedup']:.2f}x faster")
            numbers.update({f"{key}nlayer{nlayer}_{k}": v for k, v in {**tr, **se}.items()})
            del model

        counts[kind] = parameter_counts(cfg, args.tasks, args.horizon, kind)
        for nlayer, n in counts[kind].items():
            ssl = f" + SSL projection {n['ssl'] / 1e6:.2f}M (training only)" if "ssl" in n else ""
            print(f"{kind} nlayer {nlayer:2d} parameters: total {n['total'] / 1e6:7.2f}M = encoder "
                  f"{n['encoder'] / 1e6:.2f}M + backbone {n['backbone'] / 1e6:.2f}M + heads {n['heads'] / 1e6:.2f}M "
                  f"({args.tasks} x {n['heads_per_task'] / 1e6:.2f}M){ssl}")
    numbers["peak_memory_mb"] = peak_memory_mb(device)
    print(f"peak memory ({'CUDA max allocated' if gpu else 'RSS'}): {numbers['peak_memory_mb']:.0f} MB")
    config = {"model": {**asdict(cfg), "latent_norm": cfg.latent_norm.value, "heads": cfg.heads.value},
              "amp": "bf16" if use_bf16 else "fp32", "compile": args.compile, "tasks": args.tasks,
              "horizon": args.horizon, "parameters": counts.get("unizero", {}), "kinds": args.kind,
              "parameters_by_kind": counts}
    report("model", config, numbers, args, device)
