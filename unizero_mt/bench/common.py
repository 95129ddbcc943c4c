"""Shared benchmark plumbing: options, device facts, work per call against the machine's matmul
peak, JSON output and side-by-side baselines.

Absolute times do not travel between machines; efficiency does. A call's FLOPs come from torch's
``FlopCounterMode`` (matmuls, convolutions, attention), its weight bytes from the parameters of
every module call it makes, and efficiency is its achieved GFLOP/s over the best GFLOP/s of one
large GEMM measured in the same run, in the same dtype and with the same threads. Both are
timed in busy time (CPU time on a CPU), so other jobs on a shared machine do not skew them.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import torch
from torch import nn
from torch.nn.modules.module import register_module_forward_hook
from torch.utils._python_dispatch import TorchDispatchMode
from torch.utils.flop_counter import FlopCounterMode, sdpa_backward_flop_count, sdpa_flop_count

from unizero_mt.atomic_io import write_json_atomic
from unizero_mt.model import Context
from unizero_mt.model.heads import TaskLinear
from unizero_mt.model.packed_linear import MKL_PACKED
from unizero_mt.model.representation import ObsKind
from unizero_mt.model.sessions import open_search
from unizero_mt.model.task_model import TaskModel
from unizero_mt.precision import autocast, configure_cuda, cpu_info
from unizero_mt.profiling import busy_time, sync
from unizero_mt.run_setup import resolve_device

CAST_MODULES = (nn.Linear, nn.Conv2d, TaskLinear)  # their weights enter matmuls, in bf16 under autocast


def add_common_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--device", default="auto", help="auto, cpu, cuda, cuda:N")
    parser.add_argument("--threads", type=int, default=1, help="torch CPU threads (1 is stable on small CPUs)")
    parser.add_argument("--json", help="write the numbers to this JSON file")
    parser.add_argument("--baseline", help="an earlier JSON of the same bench: print the ratio to it")


def setup(args: argparse.Namespace) -> torch.device:
    """Threads and device; a missing ``--baseline`` fails here, before any measuring."""
    if args.baseline and not Path(args.baseline).exists():
        raise SystemExit(f"--baseline {args.baseline}: no such file")
    torch.set_num_threads(args.threads)
    device = resolve_device(args.device, key="--device")
    configure_cuda(device, tf32=True)  # the training defaults (train.tf32, cudnn.benchmark)
    return device


class OpCounter(TorchDispatchMode):
    """Counts dispatched aten ops, and those that are not views (kernel launches on a GPU)."""

    def __init__(self):
        super().__init__()
        self.ops = 0
        self.kernels = 0

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        self.ops += 1
        self.kernels += not func.is_view
        return func(*args, **(kwargs or {}))


def seconds_for(step: Callable[[], object], count: int, device: torch.device) -> float:
    """Wall seconds of ``count`` calls of ``step``, waiting for the device's queued work at the end."""
    sync(device)
    start = time.perf_counter()
    for _ in range(count):
        step()
    sync(device)
    return time.perf_counter() - start


def cpu_name() -> str:
    return cpu_info().model


def wall_and_busy_seconds(step: Callable[[], object], count: int, device: torch.device) -> tuple[float, float]:
    """Wall and busy seconds (``profiling.busy_time``) of ``count`` calls of ``step``: on a shared
    machine busy time is the steadier measure of the work, wall time is what a run waits."""
    sync(device)
    busy = busy_time(device)
    wall = seconds_for(step, count, device)
    return wall, busy_time(device) - busy


def device_facts(device: torch.device) -> dict[str, Any]:
    info = cpu_info()
    facts = {"device": str(device), "torch": torch.__version__, "threads": torch.get_num_threads(),
             "cpu": info.model, "cpu_flags": info.summary(), "cores": os.cpu_count()}
    if device.type == "cuda":
        facts["gpu"] = torch.cuda.get_device_name(device)
    return facts


def machine_line(device: torch.device) -> str:
    """The facts every speed figure is printed with: device, CPU model and flags, threads, torch."""
    facts = device_facts(device)
    gpu = f"{facts['gpu']}; " if "gpu" in facts else ""
    return f"{gpu}CPU {facts['cpu_flags']}; {facts['threads']} torch threads; torch {facts['torch']}"


@dataclass
class CallCost:
    flops: float  # per call
    weight_bytes: float  # parameter bytes its module calls read (a module called twice reads twice)


def _cpu_attention_flops(query, key, value, *args, out_shape=None, **kwargs) -> int:
    return sdpa_flop_count(query, key, value)


def _cpu_attention_backward_flops(grad_out, query, key, value, *args, out_shape=None, **kwargs) -> int:
    return sdpa_backward_flop_count(grad_out, query, key, value)


def _packed_linear_flops(x_shape, packed_shape, weight_shape, *args, out_shape=None, **kwargs) -> int:
    return 2 * math.prod(x_shape) * weight_shape[0]  # x [.., in] times weight [out, in]


# FlopCounterMode knows the CUDA attention kernels only; these are the CPU's, and MKL's packed Linear.
CPU_FLOPS = {
    torch.ops.aten._scaled_dot_product_flash_attention_for_cpu: _cpu_attention_flops,
    torch.ops.aten._scaled_dot_product_flash_attention_for_cpu_backward: _cpu_attention_backward_flops,
    **({torch.ops.mkl._mkl_linear: _packed_linear_flops} if MKL_PACKED else {}),
}


class WeightReads:
    """A global module forward hook summing the parameter bytes each module call reads.

    Weights that autocast casts for a matmul count at the bf16 size; an Embedding reads only its
    looked-up rows; backward passes are not counted.
    """

    def __init__(self):
        self.bytes = 0

    def __call__(self, module: nn.Module, args: Any, output: Any) -> None:
        if isinstance(module, nn.Embedding):
            self.bytes += output.numel() * output.element_size()
            return
        for p in module.parameters(recurse=False):
            cast = isinstance(module, CAST_MODULES) and torch.is_autocast_enabled(p.device.type)
            self.bytes += p.numel() * (torch.get_autocast_dtype(p.device.type).itemsize if cast else p.element_size())


def call_cost(fn: Callable[[], object]) -> CallCost:
    """FLOPs and weight bytes of one call of ``fn`` (it runs once, slowly, under the counters)."""
    flops = FlopCounterMode(display=False, custom_mapping=CPU_FLOPS)
    reads = WeightReads()
    handle = register_module_forward_hook(reads)
    try:
        with flops:
            fn()
    finally:
        handle.remove()
    return CallCost(float(flops.get_total_flops()), float(reads.bytes))


def recurrent_step_cost(model: TaskModel, task_ids: torch.Tensor, context_steps: int, num_simulations: int,
                        bf16: bool) -> tuple[CallCost, float]:
    """The work of one ``session.expand`` of a root's first child, for roots of ``task_ids`` [R]
    under full contexts, and its ``kernel_seconds``. Deeper nodes attend over more keys, up to the
    model's step window; the linears, which dominate, cost the same at every depth."""
    device, roots = task_ids.device, task_ids.shape[0]
    action_size = model.num_actions if model.continuous else None
    if model.continuous:
        frames = torch.rand(roots, *model.obs_shape, device=device)  # padded observation vectors
        action = torch.zeros(roots, model.num_actions, device=device)
    else:
        high = 256 if model.obs.kind is ObsKind.frames else 2  # frames, or MinAtar's 0/1 planes
        frames = torch.randint(0, high, (roots, *model.obs_shape), dtype=torch.uint8, device=device)
        action = torch.zeros(roots, dtype=torch.long, device=device)
    empty = Context.empty(roots, context_steps, model.latent_dim, device, action_size)
    context = Context(torch.rand_like(empty.latents), empty.actions, torch.full((roots,), context_steps, device=device))
    child = torch.ones(roots, dtype=torch.long, device=device)
    with torch.no_grad(), autocast(device, bf16):
        session, _, _ = open_search(model, frames, task_ids, context, num_simulations)

        def expand() -> None:
            session.expand(child - 1, action, child)

        return call_cost(expand), kernel_seconds(expand, device, calls=10, warmup=1)


def matmul_peak(device: torch.device, bf16: bool, size: int | None = None, repeats: int = 5) -> float:
    """GFLOP/s of the fastest of ``repeats`` square GEMMs (2048 on a CPU, 8192 on a GPU), in the
    run's dtype and torch threads, in busy time: the machine's practical peak."""
    n = size or (8192 if device.type == "cuda" else 2048)
    dtype = torch.bfloat16 if bf16 else torch.float32
    a, b = (torch.randn(n, n, device=device).to(dtype) for _ in range(2))
    seconds_for(lambda: a @ b, 1, device)  # warm-up
    return 2 * n ** 3 / min(wall_and_busy_seconds(lambda: a @ b, 1, device)[1] for _ in range(repeats)) / 1e9


def _is_kernel(op: str) -> bool:
    """Whether a profiled op is one of those that carry the FLOPs: a matmul, a convolution or attention."""
    name = op.rsplit("::", 1)[-1]
    return (name in ("mm", "addmm", "bmm", "baddbmm", "_mkl_linear") or "convolution" in name
            or name.startswith("_scaled_dot_product") or name.startswith("_efficient_attention")
            or name.startswith("_flash_attention"))


def _own_device_micros(event: Any) -> float:
    if hasattr(event, "self_device_time_total"):
        return event.self_device_time_total
    return event.self_cuda_time_total  # torch < 2.4


def kernel_seconds(fn: Callable[[], object], device: torch.device, calls: int = 1, warmup: int = 0) -> float:
    """Seconds one call of ``fn`` (the mean of ``calls``, after ``warmup`` unprofiled ones) spends
    inside its matmul, convolution and attention ops, from ``torch.profiler`` (their own CPU time on
    a CPU, the device time of their kernels on a GPU).

    What is left of the call's busy time is everything else: elementwise ops, norms, indexing,
    copies, Python and dispatch. Kernel time over FLOPs says how fast the kernels themselves run.
    On a CPU the profiler's op times are wall time, which a shared machine stretches by the waits
    for a core; they are scaled by the profiled block's busy (CPU) time over its wall time, so the
    result is in the same busy clock as the call's own time.
    """
    from torch.profiler import ProfilerActivity, profile

    cuda = device.type == "cuda"
    activities = [ProfilerActivity.CPU, *([ProfilerActivity.CUDA] if cuda else [])]
    for _ in range(warmup):
        fn()
    with profile(activities=activities) as prof:
        wall, busy = time.perf_counter(), busy_time(device)
        for _ in range(calls):
            fn()
        sync(device)
        wall, busy = time.perf_counter() - wall, busy_time(device) - busy
    micros = sum(_own_device_micros(e) if cuda else e.self_cpu_time_total
                 for e in prof.key_averages() if _is_kernel(e.key))
    stretch = 1.0 if cuda else min(1.0, busy / max(wall, 1e-9) / max(1, torch.get_num_threads()))
    return micros * stretch / 1e6 / calls


def efficiency(name: str, cost: CallCost, seconds: float, peak_gflop_per_s: float,
               kernel_s: float | None = None) -> dict[str, float]:
    """The machine-neutral figures of a call that takes ``seconds`` of busy time, against a peak
    measured the same way; ``name`` prefixes the keys. With ``kernel_s`` (``kernel_seconds``), also
    the kernels' share of the call and their own efficiency: a call can be slow because its kernels
    run far from the peak, or because time goes outside them."""
    achieved = cost.flops / seconds / 1e9
    figures = {f"{name}_gflop": cost.flops / 1e9, f"{name}_weight_mb": cost.weight_bytes / 1e6,
               f"{name}_gflop_per_s": achieved, f"{name}_weight_gb_per_s": cost.weight_bytes / seconds / 1e9,
               f"{name}_efficiency": achieved / peak_gflop_per_s}
    if kernel_s:
        figures.update({f"{name}_kernel_ms": 1e3 * kernel_s, f"{name}_kernel_share": kernel_s / seconds,
                        f"{name}_kernel_efficiency": cost.flops / kernel_s / 1e9 / peak_gflop_per_s})
    return figures


def reset_peak_memory(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.empty_cache()
        torch.cuda.reset_peak_memory_stats(device)


def peak_memory_mb(device: torch.device) -> float:
    """Peak GPU memory allocated, or this process's peak RSS on CPU."""
    if device.type == "cuda":
        return torch.cuda.max_memory_allocated(device) / 2**20
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def report(name: str, config: dict, numbers: dict[str, float], args: argparse.Namespace,
           device: torch.device) -> None:
    """Print the numbers (with ratios to ``--baseline``) and write ``--json``."""
    baseline = json.loads(Path(args.baseline).read_text()).get("numbers", {}) if args.baseline else {}
    print(f"{name} on {device} ({machine_line(device)}):")
    for key, value in numbers.items():
        line = f"  {key:36s} {value:12.4g}"
        if key in baseline and baseline[key]:
            line += f"   (baseline {baseline[key]:.4g}, ratio {value / baseline[key]:.2f}x)"
        print(line)
    if args.json:
        out = {"bench": name, **device_facts(device), "config": config, "numbers": numbers}
        write_json_atomic(Path(args.json), out)
        print(f"wrote {args.json}")


def bench_main(name: str, doc: str, reference: list[str], measure: Callable[..., dict[str, float]],
               count_flag: str, count_default: int) -> None:
    """The command line shared by the config-driven benches: options, Hydra overrides, report."""
    from unizero_mt.hydra_app import compose

    parser = argparse.ArgumentParser(description=doc, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_common_args(parser)
    parser.add_argument(f"--{count_flag}", type=int, default=count_default, dest="count")
    parser.add_argument("--warmup", type=int, default=1)
    parser.add_argument("overrides", nargs="*", help="hydra overrides (after --); default: the reference config")
    args = parser.parse_args()
    device = setup(args)
    overrides = args.overrides or reference
    cfg = compose([*overrides, f"train.device={device}"])
    report(name, {"overrides": overrides}, measure(cfg, device, args.count, args.warmup), args, device)
