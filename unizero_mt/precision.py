"""Mixed precision: bf16 autocast where the hardware computes bf16 natively, fp32 elsewhere."""
from __future__ import annotations

from contextlib import nullcontext

import torch

from unizero_mt.config import Precision


def native_bf16(device: torch.device) -> bool:
    """CUDA GPUs with bf16 support, or CPUs with AVX-512 BF16 / AMX (oneDNN bf16 kernels)."""
    if device.type == "cuda":
        return torch.cuda.is_bf16_supported()
    return bool(torch.backends.mkldnn.is_available() and torch.ops.mkldnn._is_mkldnn_bf16_supported())


def uses_bf16(device: torch.device, precision: Precision | str) -> bool:
    precision = Precision(precision)
    if precision is Precision.auto:
        return native_bf16(device)
    return precision is Precision.bf16


def autocast(device: torch.device, bf16: bool):
    """The autocast context for model calls; float32 outputs are the model's job."""
    return torch.autocast(device.type, dtype=torch.bfloat16) if bf16 else nullcontext()
