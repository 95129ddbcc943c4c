"""The optimizers and the learning-rate schedule.

UniZero (``train.optimizer=adamw``): AdamW as LightZero's UniZero configures it (nanoGPT-style): betas
(0.9, 0.95), weight decay on weight matrices and conv kernels only. MuZero w/ SSL (``sgd``): SGD with
momentum ``train.sgd_momentum`` (0.9, LightZero's), the same decay split.

``train.lr_schedule=steps`` is the paper's 0.2 -> 0.02 -> 0.002 for MuZero (EfficientZero's steps):
``train.lr``, times 0.1 from each boundary on, the boundaries ``train.lr_boundaries`` being fractions
of the run's updates (replay_ratio x env_steps) by default, so that every budget sees all three rates;
with ``train.lr_boundary_unit=updates`` they are update counts, as LightZero's piecewise schedule
(x0.1 at 25k and x0.01 at 50k updates: MuZero's paper recipe), which a short run never reaches.
The rate is a function of the update count (and, for fractions, of train.env_steps) alone.

A parameter is decayed when it has two or more dims and is neither a bias nor an embedding table:
linear and conv weights, and the per-task heads' stacked ``[T, in, out]`` weights. Biases (the
heads' stacked ``[T, out]`` biases too), norm scales and shifts, and embedding tables (excluded
by module type: they are 2-D) are not.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import nn

from unizero_mt.config import LrBoundaryUnit, Optimizer, TrainConfig
from unizero_mt.config import LrSchedule as ScheduleKind

FUSED_DEVICES = ("cpu", "cuda")


def decay_split(model: nn.Module) -> tuple[list[str], list[str]]:
    """Names of the parameters with and without weight decay, in ``named_parameters`` order."""
    embeddings = {f"{name}.{p}" if name else p for name, module in model.named_modules()
                  if isinstance(module, nn.Embedding) for p, _ in module.named_parameters(recurse=False)}
    decay, no_decay = [], []
    for name, param in model.named_parameters():
        is_matrix = param.ndim >= 2 and name.rsplit(".", 1)[-1] != "bias" and name not in embeddings
        (decay if is_matrix else no_decay).append(name)
    return decay, no_decay


def make_optimizer(model: nn.Module, tc: TrainConfig) -> torch.optim.Optimizer:
    """AdamW or SGD with two parameter groups: ``train.weight_decay`` on ``decay_split``'s first list, 0 on the
    other.

    AdamW's fused kernel (one pass over all parameters, where torch has it: CPU and CUDA) does the same update as
    the per-tensor loop; a small model has ~50 parameter tensors, and on one CPU core the loop's step took
    8.4 ms against 2.4 ms fused (``+experiment=minatar_cpu``, 0.75M parameters).
    """
    params = dict(model.named_parameters())
    decay, no_decay = decay_split(model)
    groups = [{"params": [params[n] for n in decay], "weight_decay": tc.weight_decay},
              {"params": [params[n] for n in no_decay], "weight_decay": 0.0}]
    if Optimizer(tc.optimizer) is Optimizer.sgd:
        return torch.optim.SGD(groups, lr=tc.lr, momentum=tc.sgd_momentum)
    fused = all(p.device.type in FUSED_DEVICES and p.dtype.is_floating_point for p in params.values())
    return torch.optim.AdamW(groups, lr=tc.lr, betas=(tc.adam_beta1, tc.adam_beta2), fused=fused or None)


@dataclass
class LrSchedule:
    """The learning rate of update ``k`` (0-based): ``lr`` x 0.1 ** (boundaries at or before k)."""

    lr: float
    boundaries: list[int]  # update counts

    @staticmethod
    def from_config(tc: TrainConfig) -> LrSchedule:
        if ScheduleKind(tc.lr_schedule) is ScheduleKind.constant:
            return LrSchedule(tc.lr, [])
        if LrBoundaryUnit(tc.lr_boundary_unit) is LrBoundaryUnit.updates:
            return LrSchedule(tc.lr, [int(b) for b in tc.lr_boundaries])
        total = math.floor(tc.replay_ratio * tc.env_steps)
        return LrSchedule(tc.lr, [math.floor(f * total) for f in tc.lr_boundaries])

    def __call__(self, update: int) -> float:
        return self.lr * 0.1 ** sum(update >= b for b in self.boundaries)


def set_lr(optimizer: torch.optim.Optimizer, lr: float) -> None:
    for group in optimizer.param_groups:
        group["lr"] = lr
