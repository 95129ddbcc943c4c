"""Checks for ``bench gpu`` that a CPU can only approximate: host syncs per phase and bf16 value decoding.

``host_syncs`` runs one update, one collection step and one buffer reanalyze and counts, per phase,
the host reads by op name (as ``tests/test_host_syncs.py`` does on a CPU) and, on CUDA, the syncs
the driver reports (``torch.cuda.set_sync_debug_mode``). ``value_decode_error`` decodes two-hot
logits of known values under the device's bf16 autocast: the search's values must stay fp32-exact.
"""
from __future__ import annotations

import traceback
import warnings
from dataclasses import replace
from typing import Callable

import numpy as np
import torch
from torch.utils._python_dispatch import TorchDispatchMode

from unizero_mt.collect import Actor, collect_step
from unizero_mt.config import Config
from unizero_mt.data.replay import sample_balanced
from unizero_mt.learn.learner import Learner
from unizero_mt.learn.reanalyze import reanalyze_buffer
from unizero_mt.model.support import Support
from unizero_mt.precision import autocast
from unizero_mt.run_setup import build_model, legal_actions, new_replay

# Ops whose result the host must wait for (bincount: its range, read to size the output on CUDA).
HOST_READ_OPS = {"_local_scalar_dense", "nonzero", "masked_select", "unique", "_unique2", "equal", "is_nonzero",
                 "bincount"}
DECODED_VALUES = (50.0, 37.3, 3.7, -12.9, 123.4)  # a bf16 matmul decodes them up to 0.59 off


class _HostReadOps(TorchDispatchMode):
    def __init__(self):
        super().__init__()
        self.ops: list[str] = []

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        name = func._schema.name.split("::")[-1]
        if name in HOST_READ_OPS and not any("torch/optim" in f.filename for f in traceback.extract_stack()):
            self.ops.append(name)  # AdamW's step counters live on the host on every device: not a sync
        return func(*args, **(kwargs or {}))


def _counted(fn: Callable[[], object], device: torch.device) -> tuple[int, int]:
    """(host-read ops, CUDA-reported syncs; -1 off CUDA) of one call of ``fn``, after one uncounted call."""
    fn()
    cuda = device.type == "cuda"
    if cuda:
        torch.cuda.synchronize(device)
    with warnings.catch_warnings(record=True) as caught, _HostReadOps() as reads:
        warnings.simplefilter("always")
        if cuda:
            torch.cuda.set_sync_debug_mode("warn")
        try:
            fn()
        finally:
            if cuda:
                torch.cuda.set_sync_debug_mode("default")
    syncs = sum("synchroniz" in str(w.message) for w in caught) if cuda else -1
    return len(reads.ops), syncs


def host_syncs(cfg: Config, device: torch.device) -> dict[str, float]:
    """Host reads and syncs of one update, one collection step and one reanalyze. On a GPU expect 0 reads
    per update (its one ``.cpu()`` copy is 1 sync), 1 per collection step (the legal-action check) and 1
    per batched search of a reanalyze; a CPU reads the tree depth per simulation on purpose."""
    from unizero_mt.bench.train import filled_replays

    cfg = replace(cfg, train=replace(cfg.train, reanalyze_batch_size=2))
    legal = legal_actions(cfg, device)
    model = build_model(cfg, legal)
    learner = Learner(model, cfg, legal)
    replays = filled_replays(cfg, model, legal, 200, cfg.train.seed)
    rng = np.random.default_rng(0)
    generator = torch.Generator(device=device).manual_seed(0)
    window = cfg.train.horizon + cfg.train.td_steps
    actor = Actor(model, cfg, legal, cfg.env.num_envs, training=True, seed=0)
    sized = replace(cfg, train=replace(cfg.train, buffer_capacity=100 * cfg.env.num_envs))
    collected = [new_replay(sized, model, legal, k) for k in range(len(actor.games))]

    def reanalyze() -> None:
        with autocast(device, learner.bf16):
            reanalyze_buffer(learner.target, replays, legal, cfg, rng, generator)

    phases = {"update": lambda: learner.update(sample_balanced(replays, cfg.train.task_batch_size, window, rng)),
              "collect_step": lambda: collect_step(actor, collected, generator), "reanalyze": reanalyze}
    numbers: dict[str, float] = {}
    for name, fn in phases.items():
        reads, syncs = _counted(fn, device)
        numbers[f"host_read_ops_per_{name}"] = reads
        if syncs >= 0:
            numbers[f"cuda_syncs_per_{name}"] = syncs
    actor.close()
    return numbers


def value_decode_error(device: torch.device) -> dict[str, float]:
    """Largest |decoded - value| of two-hot logits for ``DECODED_VALUES`` under bf16 autocast (fp32-exact: ~1e-4)."""
    support = Support(101)
    x = torch.tensor(DECODED_VALUES, device=device)
    logits = support.two_hot(x).clamp_min(1e-12).log()
    with autocast(device, True):
        decoded = support.to_scalar(logits)
    return {"value_decode_max_error": float((decoded - x).abs().max())}


def gpu_checks(cfg: Config, device: torch.device) -> dict[str, float]:
    return {**value_decode_error(device), **host_syncs(cfg, device)}
