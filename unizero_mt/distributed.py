"""Data-parallel training across processes (torchrun): tasks split over ranks, gradients summed.

Every rank holds the whole model and collects, buffers and trains on its own tasks only. The
single-process loss is the mean over all T tasks of each task's loss; each rank's loss is the sum of
its own tasks' losses divided by T (``Learner``), so the sum of the ranks' gradients is the
single-process gradient, for shared parameters and per-task heads alike and for any split of the
tasks (an uneven one too). Gradient clipping then sees the same global norm on every rank, and
identical gradients give identical weights everywhere.

Gradients are summed by the device's backend (NCCL on GPUs); everything else (object gathers, flags,
barriers) runs on a gloo group on the host, so waiting on a rank that evaluates or writes a checkpoint
holds no GPU stream. Both honour ``train.dist_timeout_s``, not NCCL's 10-minute default.
"""
from __future__ import annotations

import os
import time
from dataclasses import dataclass
from datetime import timedelta
from typing import Any

import torch
import torch.distributed as dist
from torch import nn


RUN_STAMP_ENV = "UNIZERO_MT_RUN_STAMP"  # rank 0's start time (epoch seconds): every rank's run folder name
_stamp_store: Any = None  # kept open: rank 0 may host the store the other ranks read the stamp from


@dataclass
class Dist:
    rank: int = 0
    world: int = 1
    local_rank: int = 0
    host_group: Any = None  # gloo group for objects, flags and barriers; None: the default group (gloo)

    @property
    def enabled(self) -> bool:
        return self.world > 1

    @property
    def is_main(self) -> bool:
        return self.rank == 0


def agree_run_stamp(timeout_s: float = 600.0) -> None:
    """Under torchrun, set ``RUN_STAMP_ENV`` on every rank to rank 0's start time, before Hydra names the
    run folder from it (``${run_stamp:...}`` in conf/config.yaml): ranks that start on either side of a
    second boundary would otherwise write to two folders. Read from torchrun's rendezvous store; keyed
    by the restart count, so a restarted group never reads the previous attempt's stamp."""
    global _stamp_store
    if int(os.environ.get("WORLD_SIZE", "1")) <= 1 or RUN_STAMP_ENV in os.environ:
        return
    store, rank, _ = next(dist.rendezvous("env://", timeout=timedelta(seconds=timeout_s)))
    key = f"unizero_mt/run_stamp/{os.environ.get('TORCHELASTIC_RESTART_COUNT', '0')}"
    if rank == 0:
        store.set(key, repr(time.time()))
    os.environ[RUN_STAMP_ENV] = store.get(key).decode()  # waits for rank 0
    _stamp_store = store


def init_from_env(device: torch.device, timeout_s: float = 10800.0) -> Dist:
    """Join the process group torchrun describes (WORLD_SIZE > 1); a single process otherwise.

    ``timeout_s`` (``train.dist_timeout_s``) bounds every collective: it must cover a rank that is
    still evaluating (``eval.max_wall_s``) or writing a checkpoint while the others wait."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return Dist()
    timeout = timedelta(seconds=timeout_s)
    if not dist.is_initialized():
        dist.init_process_group(backend="nccl" if device.type == "cuda" else "gloo", timeout=timeout)
    host_group = dist.new_group(backend="gloo", timeout=timeout) if dist.get_backend() != "gloo" else None
    return Dist(dist.get_rank(), dist.get_world_size(), int(os.environ.get("LOCAL_RANK", "0")), host_group)


def rank_device(device: torch.device, ctx: Dist) -> torch.device:
    """This rank's GPU: LOCAL_RANK modulo the visible devices (a Slurm task may see only its own GPU)."""
    if device.type == "cuda" and ctx.enabled:
        index = ctx.local_rank % torch.cuda.device_count()
        torch.cuda.set_device(index)
        return torch.device("cuda", index)
    return device


def split_tasks(num_tasks: int, ctx: Dist) -> list[int]:
    """Contiguous, near-equal blocks of task ids per rank."""
    if num_tasks < ctx.world:
        raise ValueError(f"{num_tasks} tasks cannot be split over {ctx.world} ranks (each rank needs a task)")
    base, extra = divmod(num_tasks, ctx.world)
    start = ctx.rank * base + min(ctx.rank, extra)
    return list(range(start, start + base + (ctx.rank < extra)))


class GradientSum:
    """Replace every gradient by its sum over ranks (one all-reduce of all gradients, flattened)."""

    def __init__(self, model: nn.Module, ctx: Dist):
        self.ctx = ctx
        self.params = [p for p in model.parameters() if p.requires_grad]

    def __call__(self) -> None:
        grads = [p.grad if p.grad is not None else torch.zeros_like(p) for p in self.params]
        flat = torch.cat([g.reshape(-1) for g in grads])
        dist.all_reduce(flat)
        offset = 0
        for p, g in zip(self.params, grads):
            p.grad = flat[offset:offset + g.numel()].view_as(g)
            offset += g.numel()


def gather_objects(obj: Any, ctx: Dist) -> list[Any]:
    """Every rank's ``obj`` (rank order) on every rank."""
    if not ctx.enabled:
        return [obj]
    out: list[Any] = [None] * ctx.world
    dist.all_gather_object(out, obj, group=ctx.host_group)
    return out


def all_true(flag: bool, ctx: Dist) -> bool:
    if not ctx.enabled:
        return flag
    t = torch.tensor([1 if flag else 0])
    dist.all_reduce(t, op=dist.ReduceOp.MIN, group=ctx.host_group)
    return bool(t.item())


def barrier(ctx: Dist) -> None:
    if ctx.enabled:
        dist.barrier(group=ctx.host_group)
