"""A Linear that multiplies with a pre-packed copy of its weight in CPU inference.

The search's recurrent step feeds a handful of rows (one token per root) through every transformer
Linear, so each product streams the whole weight for little arithmetic. A general GEMM repacks the
weight into its kernel's panel layout on every call; MKL's packed GEMM does that once and reuses the
packed copy (``bench model`` measures the recurrent step with and without it). A packed copy is made
for one number of rows; the two most recent row counts are kept (a search alternates its root step
and its expansions), and a copy is rebuilt whenever the weight may have changed: its version counter moved
(in-place updates: target-network updates, ``load_state_dict``) or any optimizer stepped since the copy was
made. The second test is needed because fused optimizers (AdamW's ``fused=True``, the CPU default here)
update weights in place without moving their version counters; a copy checked by version alone would let
the search act with the weights of its first call for a whole run. Each kept copy
adds about one weight's size of resident memory (``packed_copy_bytes``, the bound the run's RAM plan uses;
a test measures it).

Only fp32 calls without gradients, of at most ``PACK_MAX_ROWS`` rows, on a CPU with MKL take this
path; training, autocast, CUDA, big products (compute-bound, where packing gains little and the copy
costs memory) and CPUs without MKL use ``F.linear`` unchanged. Results match it to float rounding.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn
from torch.optim.optimizer import register_optimizer_step_post_hook

MKL_PACKED = torch.backends.mkl.is_available() and hasattr(torch.ops.mkl, "_mkl_linear")
PACK_MAX_ROWS = 256  # covers the search's products (16 and 144 rows at the reference config)
KEPT_ROW_COUNTS = 2
_optimizer_steps = 0  # optimizer steps taken in this process, by any optimizer (``_count_step``)


def _count_step(optimizer: torch.optim.Optimizer, args: tuple, kwargs: dict) -> None:
    global _optimizer_steps
    _optimizer_steps += 1


register_optimizer_step_post_hook(_count_step)


def _cpu_autocast_on() -> bool:
    try:
        return torch.is_autocast_enabled("cpu")
    except TypeError:  # torch < 2.4 has no device argument
        return torch.is_autocast_cpu_enabled()


def _compiling() -> bool:
    compiler = getattr(torch, "compiler", None)
    if compiler is not None and hasattr(compiler, "is_compiling"):
        return compiler.is_compiling()
    return torch._dynamo.is_compiling()  # torch < 2.3


class PackedLinear(nn.Linear):
    """``nn.Linear`` (same parameters and state dict) with MKL-packed weights in CPU fp32 inference."""

    def __init__(self, in_features: int, out_features: int, bias: bool = True):
        super().__init__(in_features, out_features, bias)
        self.use_packed = MKL_PACKED
        self._packed: dict[int, tuple[tuple[int, int, int], Tensor]] = {}  # rows -> ((ptr, version, steps), copy)

    def _packs(self, x: Tensor, weight: Tensor) -> bool:
        # Under torch.compile the plain product is traced: Inductor cannot lower a packed copy made outside it.
        return (self.use_packed and x.device.type == "cpu" and x.dtype == torch.float32
                and weight.dtype == torch.float32 and not torch.is_grad_enabled() and not _cpu_autocast_on()
                and not _compiling())

    def forward(self, x: Tensor) -> Tensor:
        weight, bias = self.weight, self.bias  # one module attribute lookup each (the search calls this a lot)
        rows = x.numel() // self.in_features
        if not 0 < rows <= PACK_MAX_ROWS or not self._packs(x, weight):
            return F.linear(x, weight, bias)
        version = (weight.data_ptr(), weight._version, _optimizer_steps)
        hit = self._packed.pop(rows, None)
        if hit is None or hit[0] != version:
            hit = (version, torch.ops.mkl._mkl_reorder_linear_weight(weight.detach(), rows))
        self._packed[rows] = hit  # most recent last
        if len(self._packed) > KEPT_ROW_COUNTS:
            del self._packed[next(iter(self._packed))]
        return torch.ops.mkl._mkl_linear(x, hit[1], weight, bias, rows)

    def __getstate__(self) -> dict:
        state = super().__getstate__()
        return {**state, "_packed": {}}  # copies (target network, checkpoints) pack their own weights


def use_packed_weights(model: nn.Module, on: bool) -> None:
    """Turn the packed path of every PackedLinear in ``model`` on or off (``bench model`` compares both)."""
    for module in model.modules():
        if isinstance(module, PackedLinear):
            module.use_packed = on and MKL_PACKED
            module._packed = {}


def packed_copy_bytes(model: nn.Module) -> int:
    """Most memory the packed copies of ``model``'s PackedLinears can hold (one weight's size per kept row count)."""
    if not MKL_PACKED:
        return 0
    return KEPT_ROW_COUNTS * sum(m.weight.numel() * m.weight.element_size() for m in model.modules()
                                 if isinstance(m, PackedLinear))
