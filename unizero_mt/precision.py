"""Mixed precision: bf16 autocast only where it is measured faster than fp32.

oneDNN reports bf16 "supported" on any AVX-512 CPU, also where it only emulates bf16 (no AMX, no
AVX512_BF16); there bf16 is ~1.7x slower than fp32. So ``precision=auto`` on a CPU asks for more:
an x86 CPU must list a native bf16 instruction (``amx_bf16`` or ``avx512_bf16`` in /proc/cpuinfo),
and then a GEMM at the model's shapes, bf16 against fp32, must be faster in bf16 at each shape.
That measurement takes ~0.1 s and is cached per machine (CPU, its flags, torch version, threads)
in ``$XDG_CACHE_HOME/unizero-mt/precision.json``. CUDA: bf16 from compute capability 8.0 (Ampere), where
tensor cores compute it; ``torch.cuda.is_bf16_supported()`` also counts the emulation of a V100 or T4.
"""
from __future__ import annotations

import json
import os
import platform
import time
from contextlib import nullcontext
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import torch

from unizero_mt.atomic_io import write_json_atomic
from unizero_mt.config import Precision

NATIVE_BF16_FLAGS = ("amx_bf16", "avx512_bf16")  # x86 instructions that compute bf16 (not emulate it)
REPORTED_FLAGS = ("amx_bf16", "avx512_bf16", "avx512f", "avx2")
GEMM_SHAPES = {"search": (16, 768, 3072), "update": (256, 768, 3072)}  # rows, in, out of a 768-wide MLP
GEMM_CALLS = 10  # timed calls per shape and dtype, interleaved; the fastest counts
BF16_MIN_SPEEDUP = 1.1  # bf16 must beat fp32 by this factor at every shape
BF16_MIN_CAPABILITY = (8, 0)  # CUDA compute capability with bf16 tensor cores (A100, H100, RTX 30xx and newer)


@dataclass(frozen=True)
class CpuInfo:
    model: str
    flags: frozenset[str] | None  # None where /proc/cpuinfo has no flags line (not Linux on x86)
    capability: str  # torch.backends.cpu.get_cpu_capability(): "AVX512" with and without bf16 units

    @property
    def native_bf16(self) -> list[str]:
        return [f for f in NATIVE_BF16_FLAGS if self.flags and f in self.flags]

    def summary(self) -> str:
        """e.g. 'Intel Xeon, flags avx512f avx2, lacks amx_bf16 avx512_bf16, torch capability AVX512'."""
        if self.flags is None:
            flags = "flags unknown"
        else:
            flags = "flags " + " ".join(f for f in REPORTED_FLAGS if f in self.flags)
            lacks = [f for f in REPORTED_FLAGS if f not in self.flags]
            flags += f", lacks {' '.join(lacks)}" if lacks else ""
        return f"{self.model}, {flags}, torch capability {self.capability}"


@lru_cache(maxsize=1)
def cpu_info() -> CpuInfo:
    model = flags = None
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                key, _, value = line.partition(":")
                if key.strip() == "model name" and model is None:
                    model = value.strip()
                elif key.strip() == "flags" and flags is None:
                    flags = frozenset(value.split())
    except OSError:
        pass
    return CpuInfo(model or platform.processor() or platform.machine(), flags, torch.backends.cpu.get_cpu_capability())


def gemm_speedups(shapes: dict[str, tuple[int, int, int]] = GEMM_SHAPES,
                  calls: int = GEMM_CALLS) -> dict[str, float]:
    """fp32 seconds / bf16 seconds of a Linear at each shape (as autocast runs it once the weight
    is cast), the two timed interleaved on the CPU; the fastest of ``calls`` counts."""
    generator = torch.Generator().manual_seed(0)
    speedups = {}
    for name, (rows, fan_in, fan_out) in shapes.items():
        x = torch.randn(rows, fan_in, generator=generator)
        w = torch.randn(fan_out, fan_in, generator=generator)
        operands = {torch.float32: (x, w), torch.bfloat16: (x.bfloat16(), w.bfloat16())}
        best = dict.fromkeys(operands, float("inf"))
        for round_ in range(calls + 1):  # round 0 warms up
            for dtype, (a, b) in operands.items():
                start = time.perf_counter()
                torch.nn.functional.linear(a, b)
                if round_:
                    best[dtype] = min(best[dtype], time.perf_counter() - start)
        speedups[name] = best[torch.float32] / best[torch.bfloat16]
    return speedups


def onednn_bf16() -> bool:
    """oneDNN has bf16 kernels here (natively or emulated: it does not say which)."""
    return bool(torch.backends.mkldnn.is_available() and torch.ops.mkldnn._is_mkldnn_bf16_supported())


def cache_file() -> Path:
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "unizero-mt" / "precision.json"


def cache_key(info: CpuInfo) -> str:
    return f"{info.summary()} | torch {torch.__version__} | {torch.get_num_threads()} threads"


def cached_speedups(info: CpuInfo) -> tuple[dict[str, float], str]:
    """This machine's bf16 GEMM speedups and where they came from; a bad cache file is re-measured."""
    path, key = cache_file(), cache_key(info)
    try:
        entries = json.loads(path.read_text())
    except (OSError, ValueError):
        entries = {}
    entries = entries if isinstance(entries, dict) else {}
    entry = entries.get(key)
    if (isinstance(entry, dict) and set(entry) == set(GEMM_SHAPES)
            and all(isinstance(v, (int, float)) and v > 0 for v in entry.values())):
        return {k: float(v) for k, v in entry.items()}, f"cached in {path}"
    speedups = gemm_speedups()
    try:
        write_json_atomic(path, {**entries, key: speedups})
        source = f"measured now, cached in {path}"
    except OSError as err:
        source = f"measured now, not cached ({err.strerror})"
    return speedups, source


@lru_cache(maxsize=None)
def _cpu_auto() -> tuple[bool, str]:
    info = cpu_info()
    x86 = platform.machine().lower() in ("x86_64", "amd64", "i686")
    if x86 and info.flags is not None and not info.native_bf16:
        return False, "fp32: the CPU has no AMX or AVX512_BF16, so bf16 would be emulated (slower)"
    if not onednn_bf16():
        return False, "fp32: oneDNN has no bf16 kernels for this CPU"
    speedups, source = cached_speedups(info)
    measured = " and ".join(f"{v:.2f}x ({k} shape)" for k, v in speedups.items())
    native = "/".join(info.native_bf16) or "no x86 bf16 flags"
    if min(speedups.values()) >= BF16_MIN_SPEEDUP:
        return True, f"bf16: the CPU has {native} and a bf16 GEMM measured {measured} the fp32 speed, {source}"
    return False, (f"fp32: the CPU has {native} but a bf16 GEMM measured {measured} the fp32 speed, "
                   f"under {BF16_MIN_SPEEDUP}x, {source}")


def precision_choice(device: torch.device, precision: Precision | str) -> tuple[bool, str]:
    """Whether model calls run under bf16 autocast, and one line saying why, for the run's log."""
    precision = Precision(precision)
    if precision is not Precision.auto:
        return precision is Precision.bf16, f"{precision.value}: set by train.precision"
    if device.type == "cuda":
        gpu = torch.cuda.get_device_name(device)
        capability = tuple(torch.cuda.get_device_capability(device))
        cc = ".".join(map(str, capability))
        if capability >= BF16_MIN_CAPABILITY:
            return True, f"bf16 (train.precision=auto): {gpu} has compute capability {cc}, with bf16 tensor cores"
        return False, (f"fp32 (train.precision=auto): {gpu} has compute capability {cc}, under 8.0: bf16 would be "
                       "emulated (slower)")
    if device.type != "cpu":
        return False, f"fp32 (train.precision=auto): bf16 is not measured on {device.type}"
    bf16, reason = _cpu_auto()
    kind, _, why = reason.partition(": ")
    return bf16, f"{kind} (train.precision=auto): {why}; CPU {cpu_info().summary()}"


def uses_bf16(device: torch.device, precision: Precision | str) -> bool:
    return precision_choice(device, precision)[0]


def autocast(device: torch.device, bf16: bool):
    """The autocast context for model calls; float32 outputs are the model's job."""
    return torch.autocast(device.type, dtype=torch.bfloat16) if bf16 else nullcontext()


def configure_cuda(device: torch.device, tf32: bool) -> str | None:
    """The cheap CUDA settings, and one line saying which, for the run's log (None off CUDA).

    TF32 (``train.tf32``) runs fp32 matmuls and convolutions on Ampere+ tensor cores, 10 mantissa bits as
    bf16 autocast keeps 7; cudnn.benchmark picks the fastest convolution per input shape, which pays for a
    fixed-shape encoder (a collection, an update and a reanalyze batch: one search each)."""
    if device.type != "cuda":
        return None
    torch.backends.cuda.matmul.allow_tf32 = tf32
    torch.backends.cudnn.allow_tf32 = tf32
    torch.backends.cudnn.benchmark = True
    return f"TF32 matmuls {'on' if tf32 else 'off'} (train.tf32), cudnn.benchmark on"
