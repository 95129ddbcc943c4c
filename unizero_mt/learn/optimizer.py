"""AdamW as LightZero's UniZero configures it (nanoGPT-style): betas (0.9, 0.95), weight decay on
weight matrices and conv kernels only.

A parameter is decayed when it has two or more dims and is neither a bias nor an embedding table:
linear and conv weights, and the per-task heads' stacked ``[T, in, out]`` weights. Biases (the
heads' stacked ``[T, out]`` biases too), norm scales and shifts, and embedding tables (excluded
by module type: they are 2-D) are not.
"""
from __future__ import annotations

import torch
from torch import nn

from unizero_mt.config import TrainConfig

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


def make_optimizer(model: nn.Module, tc: TrainConfig) -> torch.optim.AdamW:
    """AdamW with two parameter groups: ``train.weight_decay`` on ``decay_split``'s first list, 0 on the other.

    The fused kernel (one pass over all parameters, where torch has it: CPU and CUDA) does the same update as
    the per-tensor loop; a small model has ~50 parameter tensors, and on one CPU core the loop's step took
    8.4 ms against 2.4 ms fused (``+experiment=minatar_cpu``, 0.75M parameters).
    """
    params = dict(model.named_parameters())
    decay, no_decay = decay_split(model)
    groups = [{"params": [params[n] for n in decay], "weight_decay": tc.weight_decay},
              {"params": [params[n] for n in no_decay], "weight_decay": 0.0}]
    fused = all(p.device.type in FUSED_DEVICES and p.dtype.is_floating_point for p in params.values())
    return torch.optim.AdamW(groups, lr=tc.lr, betas=(tc.adam_beta1, tc.adam_beta2), fused=fused or None)
