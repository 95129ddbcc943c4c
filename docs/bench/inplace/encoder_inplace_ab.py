"""A/B of the encoder's activations in place vs out of place, alternating in one process, one thread.

    python docs/bench/inplace/encoder_inplace_ab.py

Reference encoder (64 channels); an update's frames: 896 without gradients (the targets pass), 640
with them (the online pass). Prints the best of 5 CPU times each way and their ratio, and checks
that both ways give the same gradients.
"""
import collections
import copy
import time

import torch

from unizero_mt.bench.common import machine_line
from unizero_mt.hydra_app import compose
from unizero_mt.model.encoder import Encoder

torch.set_num_threads(1)
encoder = Encoder(compose(["tasks=atari2", "model=single"]).model)
activations = [m for m in encoder.modules() if isinstance(m, torch.nn.LeakyReLU)]
no_grad_frames = torch.randint(0, 255, (896, 3, 64, 64), dtype=torch.uint8)
grad_frames = torch.randint(0, 255, (640, 3, 64, 64), dtype=torch.uint8)


def set_in_place(on: bool) -> None:
    for module in activations:
        module.inplace = on


def without_grad() -> None:
    with torch.no_grad():
        encoder(no_grad_frames)


def with_grad() -> None:
    encoder.zero_grad(set_to_none=True)
    encoder(grad_frames).sum().backward()


def cpu_seconds(fn) -> float:
    start = time.process_time()
    fn()
    return time.process_time() - start


print(machine_line(torch.device("cpu")))
without_grad()
with_grad()
times = collections.defaultdict(list)
for _ in range(5):
    for on in (False, True):
        set_in_place(on)
        times[on, "no grad"].append(cpu_seconds(without_grad))
        times[on, "forward+backward"].append(cpu_seconds(with_grad))
for kind in ("no grad", "forward+backward"):
    before, after = min(times[False, kind]), min(times[True, kind])
    print(f"{kind}: out of place {before:.3f} s, in place {after:.3f} s, ratio {before / after:.3f}x")
reference = copy.deepcopy(encoder)
set_in_place(True)
for module in reference.modules():
    if isinstance(module, torch.nn.LeakyReLU):
        module.inplace = False
for model in (encoder, reference):
    model.zero_grad(set_to_none=True)
    model(grad_frames[:16]).square().sum().backward()
same = all(torch.allclose(p.grad, q.grad, rtol=1e-5, atol=1e-6) for p, q in zip(encoder.parameters(),
                                                                                reference.parameters()))
print("same gradients:", same)
