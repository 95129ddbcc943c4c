"""precision=auto picks bf16 only where it measures faster; the measurement is cached per machine."""
import json

import pytest
import torch

from unizero_mt import precision
from unizero_mt.precision import CpuInfo, precision_choice

CPU = torch.device("cpu")
AMX = CpuInfo("Xeon with AMX", frozenset({"amx_bf16", "avx512_bf16", "avx512f", "avx2"}), "AVX512")
EMULATED = CpuInfo("Xeon without bf16 units", frozenset({"avx512f", "avx2"}), "AVX512")


@pytest.fixture
def machine(monkeypatch, tmp_path):
    """A fake CPU (x86, oneDNN bf16 'supported') with a counted, fake GEMM timing; cache under tmp_path."""
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    monkeypatch.setattr(precision.platform, "machine", lambda: "x86_64")
    monkeypatch.setattr(precision, "onednn_bf16", lambda: True)
    calls = []

    def install(info: CpuInfo, speedups: dict[str, float]):
        monkeypatch.setattr(precision, "cpu_info", lambda: info)
        monkeypatch.setattr(precision, "gemm_speedups", lambda: calls.append(1) or dict(speedups))
        precision._cpu_auto.cache_clear()
        return calls

    yield install
    precision._cpu_auto.cache_clear()


def test_cpu_without_bf16_units_runs_fp32_without_measuring(machine):
    calls = machine(EMULATED, {"search": 9.0, "update": 9.0})
    bf16, reason = precision_choice(CPU, "auto")
    assert not bf16 and reason.startswith("fp32") and "emulated" in reason and "lacks amx_bf16" in reason
    assert calls == []


def test_cpu_with_bf16_units_runs_bf16_only_if_measured_faster_at_every_shape(machine):
    machine(AMX, {"search": 2.5, "update": 5.0})
    bf16, reason = precision_choice(CPU, "auto")
    assert bf16 and reason.startswith("bf16") and "2.50x (search shape)" in reason
    machine(AMX, {"search": 0.9, "update": 5.0})  # a new machine: its own cache entry
    precision.cache_file().unlink()
    bf16, reason = precision_choice(CPU, "auto")
    assert not bf16 and reason.startswith("fp32") and "0.90x" in reason


def test_measurement_is_cached_and_a_corrupt_cache_is_measured_again(machine):
    calls = machine(AMX, {"search": 2.0, "update": 4.0})
    assert precision_choice(CPU, "auto")[0]
    precision._cpu_auto.cache_clear()
    bf16, reason = precision_choice(CPU, "auto")
    assert bf16 and len(calls) == 1 and "cached in" in reason
    path = precision.cache_file()
    key = precision.cache_key(AMX)
    assert json.loads(path.read_text())[key] == {"search": 2.0, "update": 4.0}
    for bad in ("{not json", "[1, 2]", json.dumps({key: {"search": "fast", "update": 1.0}}),
                json.dumps({key: {"search": -1.0, "update": 1.0}})):
        path.write_text(bad)
        precision._cpu_auto.cache_clear()
        assert precision_choice(CPU, "auto")[0]
        assert json.loads(path.read_text())[key] == {"search": 2.0, "update": 4.0}
    assert len(calls) == 5


def test_unwritable_cache_still_decides(machine, tmp_path):
    machine(AMX, {"search": 2.0, "update": 4.0})
    (tmp_path / "unizero-mt").write_text("a file where the cache folder should be")
    bf16, reason = precision_choice(CPU, "auto")
    assert bf16 and "not cached" in reason


def test_explicit_precision_and_cuda_branch(machine, monkeypatch):
    calls = machine(EMULATED, {"search": 2.0, "update": 4.0})
    assert precision_choice(CPU, "bf16") == (True, "bf16: set by train.precision")
    assert precision_choice(CPU, "fp32")[0] is False
    monkeypatch.setattr(torch.cuda, "get_device_name", lambda device=None: "Fake GPU")
    monkeypatch.setattr(torch.cuda, "is_bf16_supported", lambda: True)  # as on a V100: emulated bf16 counts
    for capability, bf16 in (((7, 0), False), ((7, 5), False), ((8, 0), True), ((9, 0), True)):
        monkeypatch.setattr(torch.cuda, "get_device_capability", lambda device=None: capability)
        chose, reason = precision_choice(torch.device("cuda"), "auto")
        assert chose is bf16 and f"compute capability {capability[0]}.{capability[1]}" in reason, reason
        assert reason.startswith("bf16" if bf16 else "fp32") and ("emulated" in reason) is not bf16
    assert calls == []


def test_real_gemm_timing_is_positive_and_machine_facts_are_read():
    speedups = precision.gemm_speedups({"tiny": (4, 32, 64)}, calls=2)
    assert set(speedups) == {"tiny"} and speedups["tiny"] > 0
    info = precision.cpu_info()
    assert info.model and info.capability == torch.backends.cpu.get_cpu_capability()
