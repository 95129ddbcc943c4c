"""PackedLinear: the same numbers as nn.Linear, packed only where it should be, repacked when weights move."""
import copy
import os
import subprocess
import sys

import pytest
import torch
import torch.nn.functional as F
from torch import nn

from unizero_mt.model.packed_linear import KEPT_ROW_COUNTS, MKL_PACKED, PACK_MAX_ROWS, PackedLinear, packed_copy_bytes

needs_mkl = pytest.mark.skipif(not MKL_PACKED, reason="this torch build has no MKL packed GEMM")


def _layer(seed: int = 0) -> PackedLinear:
    torch.manual_seed(seed)
    return PackedLinear(24, 40)


@needs_mkl
@pytest.mark.parametrize("shape", [(16, 24), (3, 1, 24), (7, 5, 24)])
def test_inference_takes_the_packed_path_and_matches_linear(shape):
    layer, x = _layer(), torch.randn(*shape)
    with torch.no_grad():
        out = layer(x)
    assert list(layer._packed) == [x.numel() // 24]
    assert out.shape == (*shape[:-1], 40)
    torch.testing.assert_close(out, F.linear(x, layer.weight, layer.bias), rtol=1e-5, atol=1e-5)


OPTIMIZERS = {  # fused AdamW updates in place without moving the weight's version counter
    "adamw_fused": lambda params: torch.optim.AdamW(params, lr=0.1, fused=True),
    "adamw_foreach": lambda params: torch.optim.AdamW(params, lr=0.1, foreach=True),
    "sgd": lambda params: torch.optim.SGD(params, lr=0.1),
}


@needs_mkl
@pytest.mark.parametrize("name", sorted(OPTIMIZERS))
def test_an_optimizer_step_or_a_state_load_repacks(name):
    layer, x = _layer(), torch.randn(8, 24)
    opt = OPTIMIZERS[name](layer.parameters())
    with torch.no_grad():
        before = layer(x)
    layer(x).square().sum().backward()
    opt.step()
    with torch.no_grad():
        after = layer(x)
        torch.testing.assert_close(after, F.linear(x, layer.weight, layer.bias), rtol=1e-5, atol=1e-5)
        assert not torch.allclose(before, after)
        layer.load_state_dict(_layer(seed=1).state_dict())
        torch.testing.assert_close(layer(x), F.linear(x, layer.weight, layer.bias), rtol=1e-5, atol=1e-5)
        rows_changed = layer(torch.randn(3, 24))
        assert list(layer._packed) == [8, 3] and rows_changed.shape == (3, 40)
        layer(torch.randn(5, 24))
        assert list(layer._packed) == [3, 5]  # the two most recent row counts
        layer(torch.randn(PACK_MAX_ROWS + 1, 24))
        assert list(layer._packed) == [3, 5]  # big products are not packed


@needs_mkl
def test_the_search_sees_every_update_of_the_projects_optimizer():
    """The learner's own optimizer (fused AdamW on CPU): after each step, inference uses the new weights."""
    from unizero_mt.config import TrainConfig
    from unizero_mt.learn.optimizer import make_optimizer

    layer, x = _layer(), torch.randn(16, 24)
    opt = make_optimizer(layer, TrainConfig(lr=0.1))
    for _ in range(3):
        layer(x).square().sum().backward()
        opt.step()
        opt.zero_grad()
        with torch.no_grad():
            torch.testing.assert_close(layer(x), F.linear(x, layer.weight, layer.bias), rtol=1e-5, atol=1e-5)


def test_training_autocast_and_disabled_packing_use_plain_linear():
    layer, x = _layer(), torch.randn(8, 24, requires_grad=True)
    layer(x).sum().backward()
    assert layer._packed == {} and x.grad is not None and layer.weight.grad is not None
    with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16):
        assert layer(x).dtype == torch.bfloat16 and layer._packed == {}
    layer.use_packed = False
    with torch.no_grad():
        layer(x)
    assert layer._packed == {}


@needs_mkl
def test_a_compiled_layer_traces_the_plain_product_in_inference():
    layer, x = _layer(), torch.randn(8, 24)
    compiled = torch.compile(layer)
    with torch.no_grad():
        torch.testing.assert_close(compiled(x), F.linear(x, layer.weight, layer.bias))


def test_copies_share_no_packed_weight_and_keep_the_linear_state_dict():
    layer = _layer()
    with torch.no_grad():
        layer(torch.randn(4, 24))
    twin = copy.deepcopy(layer)
    assert twin._packed == {}
    assert set(layer.state_dict()) == set(nn.Linear(24, 40).state_dict())


@needs_mkl
def test_the_memory_bound_counts_one_weight_per_kept_row_count():
    model = nn.Sequential(_layer(), nn.Linear(40, 3), PackedLinear(40, 8))
    assert packed_copy_bytes(model) == KEPT_ROW_COUNTS * 4 * (40 * 24 + 8 * 40)


@needs_mkl
@pytest.mark.skipif(not os.path.exists("/proc/self/statm"), reason="reads Linux's resident-memory counter")
def test_a_packed_copy_adds_about_one_weight_of_resident_memory():
    """What packed_copy_bytes assumes, measured in a fresh process (freed memory there is not reused)."""
    code = """
import os
import torch
from unizero_mt.model.packed_linear import PackedLinear
torch.set_num_threads(1)
layers = [PackedLinear(768, 3072) for _ in range(16)]
def resident():
    return int(open('/proc/self/statm').read().split()[1]) * os.sysconf('SC_PAGE_SIZE')
before = resident()
with torch.no_grad():
    for layer in layers:
        layer(torch.zeros(16, 768))
print((resident() - before) / sum(l.weight.numel() * 4 for l in layers))
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    assert 0.5 < float(out.stdout.strip().splitlines()[-1]) < 1.5, out.stdout
