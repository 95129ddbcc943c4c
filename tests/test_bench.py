"""Every benchmark entry point runs end to end at tiny size and writes comparable JSON."""
import json
import re
import subprocess
import sys

import pytest
import torch

TINY = ["tasks=atari2", "+experiment=smoke", "env.num_envs=2", "search.num_simulations=3", "train.task_batch_size=2"]


def bench(*args):
    out = subprocess.run([sys.executable, "-m", "unizero_mt.bench", *args], capture_output=True, text=True,
                         timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    return out.stdout


def test_collect_and_train_benches_write_json_and_compare_to_a_baseline(tmp_path):
    first = tmp_path / "collect.json"
    bench("collect", "--steps", "2", "--json", str(first), "--", *TINY)
    numbers = json.loads(first.read_text())["numbers"]
    assert numbers["env_steps_per_s"] > 0
    assert {"split_root_step_s", "split_search_model_s", "split_search_tree_s", "split_env_step_s",
            "split_host_to_device_s", "split_device_to_host_s"} <= set(numbers)
    again = bench("collect", "--steps", "2", "--baseline", str(first), "--", *TINY)
    line = next(row for row in again.splitlines() if row.split()[:1] == ["env_steps_per_s"])
    value, base, ratio = (float(x) for x in re.fullmatch(
        r"\s*env_steps_per_s\s+(\S+)\s+\(baseline (\S+), ratio (\S+)x\)", line).groups())
    assert base == pytest.approx(numbers["env_steps_per_s"], rel=1e-3)
    assert ratio == pytest.approx(value / base, abs=0.006)
    train = tmp_path / "train.json"
    bench("train", "--updates", "2", "--json", str(train), "--", *TINY)
    split = json.loads(train.read_text())["numbers"]
    assert {"split_sample_s", "split_targets_s", "split_encoder_s", "split_transformer_s", "split_heads_s",
            "split_loss_s", "split_backward_s", "split_optimizer_s", "split_ema_s"} <= set(split)
    assert 0 < numbers["busy_ms_per_root"] and 0 < split["busy_ms_per_window"]
    assert 0 < split["encoder_mflop_per_frame"] / 1e3 < split["update_gflop"]  # one frame, a part of the update
    for part, name in ((numbers, "recurrent_step"), (split, "update")):
        assert part[f"{name}_gflop"] > 0 and part[f"{name}_weight_mb"] > 0
        assert part[f"{name}_efficiency"] == pytest.approx(
            part[f"{name}_gflop_per_s"] / part["matmul_peak_gflop_per_s"], rel=1e-6)


@pytest.mark.parametrize("suite", ["tasks=minatar2", "tasks=dmc3"])
def test_train_bench_split_covers_the_update(suite):
    from unizero_mt.bench.train import SPLIT, measure_train
    from unizero_mt.hydra_app import compose

    torch.set_num_threads(1)
    cfg = compose([suite, "+experiment=smoke", "train.task_batch_size=2", "train.device=cpu"])
    numbers = measure_train(cfg, torch.device("cpu"), 3, 1)
    stages = {k: numbers[f"split_{k}_s"] for k in SPLIT}
    # Every stage ran and was timed; "dynamics" is MuZero's unroll, which a UniZero update does not have.
    assert stages["dynamics"] == 0 and all(v > 0 for k, v in stages.items() if k not in ("sample", "dynamics")), stages
    total = numbers["split_update_s"]
    # How much of the update the named stages hold is the bench's reading, not a test's (it depends on the
    # machine's load: at this tiny size the glue between them reached 27% under load, at the presets 1-9%,
    # docs/bench/tier/run1); here only that the split adds up.
    assert sum(stages.values()) + numbers["split_other_s"] == pytest.approx(total, rel=1e-9)
    assert numbers["split_pass_slowdown"] == pytest.approx(total / numbers["seconds_per_update"], rel=1e-6)


def test_gpu_profile_code_path_runs_quick_on_cpu(tmp_path):
    out = tmp_path / "gpu.json"
    bench("gpu", "--quick", "--json", str(out))
    result = json.loads(out.read_text())
    numbers = result["numbers"]
    assert result["config"]["failed"] == []
    for key in ("collect_env_steps_per_s", "updates_per_s", "projected_collect_hours", "projected_train_hours",
                "tree_cpu_way_us_per_sim", "tree_accelerator_way_us_per_sim", "step_eager_ms",
                "search_eager_ms_per_sim", "search_static_ms_per_sim"):
        assert 0 < numbers[key] < float("inf"), key
    assert numbers["search_static_same_visits"] == 1.0 and "search_graph_ms_per_sim" not in numbers  # no CUDA
    assert numbers["tree_accelerator_way_kernels_per_sim"] < numbers["tree_cpu_way_kernels_per_sim"]
    assert numbers["value_decode_max_error"] < 1e-3  # bf16 autocast on the CPU: the expectation stays fp32
    assert numbers["host_read_ops_per_update"] == 0  # the CPU path reads the tree per simulation on purpose


def test_unknown_bench_is_a_usage_error():
    out = subprocess.run([sys.executable, "-m", "unizero_mt.bench", "nope"], capture_output=True, text=True)
    assert out.returncode == 2 and "usage" in out.stderr


def test_gpu_profile_part_that_fails_is_reported_and_the_rest_runs(capsys):
    from unizero_mt.bench.gpu import run_phase

    failures: list[str] = []

    def out_of_memory():
        raise RuntimeError("CUDA out of memory (stand-in)")

    assert run_phase("collect", out_of_memory, failures) is None
    assert run_phase("train", lambda: {"updates_per_s": 2.0}, failures) == {"updates_per_s": 2.0}
    assert failures == ["collect"]
    assert "CUDA out of memory (stand-in)" in capsys.readouterr().err


def test_call_cost_counts_matmul_and_cpu_attention_flops_and_weight_bytes():
    from unizero_mt.bench.common import call_cost
    from unizero_mt.model.packed_linear import PackedLinear

    linear = torch.nn.Linear(8, 16)
    x = torch.randn(4, 8)
    cost = call_cost(lambda: linear(x))
    assert cost.flops == 2 * 4 * 8 * 16 and cost.weight_bytes == (8 * 16 + 16) * 4
    with torch.autocast("cpu", dtype=torch.bfloat16):
        assert call_cost(lambda: linear(x)).weight_bytes == (8 * 16 + 16) * 2
    packed = PackedLinear(8, 16)
    with torch.no_grad():  # MKL's packed product, where this torch has it
        assert call_cost(lambda: packed(x)).flops == 2 * 4 * 8 * 16
    q, k, v = (torch.randn(1, 2, 3, 4) for _ in range(3))  # [B, heads, T, head dim]
    mask = torch.ones(1, 1, 3, 3, dtype=torch.bool)
    attention = call_cost(lambda: torch.nn.functional.scaled_dot_product_attention(q, k, v, attn_mask=mask))
    assert attention.flops == 2 * (2 * 2 * 3 * 4 * 3)  # scores and output, each 2 * heads * T * d * S


def test_recurrent_step_cost_grows_by_one_block_per_layer():
    """Two single-token passes: one more layer adds 2 x (its linears for R rows + attention over S keys)."""
    from unizero_mt.bench.common import recurrent_step_cost
    from unizero_mt.config import ModelConfig
    from unizero_mt.model import WorldModel

    roots, d, context, horizon = 4, 32, 4, 10
    tasks = torch.arange(roots) % 2
    costs = []
    for nlayer in (1, 2):
        torch.manual_seed(0)
        cfg = ModelConfig(latent_dim=d, nlayer=nlayer, nhead=2, encoder_channels=8, head_hidden=16)
        cost, kernel_s = recurrent_step_cost(WorldModel(cfg, 2, 6, horizon).eval(), tasks, context, 5, bf16=False)
        costs.append(cost)
        assert kernel_s > 0
    start = 2 * context + 1  # keys before the new tokens: the context's, then the root's latent (on a CPU
    # the session reads only the path's filled slots)
    linear = 2 * roots * 12 * d * d  # qkv 3D^2 + proj D^2 + MLP 8D^2 multiply-adds per token
    attention = 2 * 2 * roots * d * ((start + 1) + (start + 2))
    assert costs[1].flops - costs[0].flops == 2 * linear + attention
    block_bytes = 4 * (12 * d * d + 9 * d + 4 * d)  # linear weights and biases, two LayerNorms
    assert costs[1].weight_bytes - costs[0].weight_bytes == 2 * block_bytes


def test_matmul_peak_and_efficiency_figures():
    from unizero_mt.bench.common import CallCost, efficiency, matmul_peak

    assert matmul_peak(torch.device("cpu"), bf16=False, size=64, repeats=2) > 0
    figures = efficiency("step", CallCost(flops=2e9, weight_bytes=1e8), seconds=0.5, peak_gflop_per_s=16.0)
    assert figures == {"step_gflop": 2.0, "step_weight_mb": 100.0, "step_gflop_per_s": 4.0,
                       "step_weight_gb_per_s": 0.2, "step_efficiency": 0.25}


def test_kernel_seconds_counts_matmul_time_and_leaves_elementwise_work_out():
    import time

    from unizero_mt.bench.common import CallCost, efficiency, kernel_seconds

    cpu = torch.device("cpu")
    a = torch.randn(384, 384)
    big = torch.randn(4_000_000)

    def matmuls() -> None:
        for _ in range(4):
            a @ a

    def elementwise() -> None:
        for _ in range(4):
            big.exp().sin()

    start = time.process_time()
    matmuls()
    matmul_time = time.process_time() - start
    assert 0.3 * matmul_time < kernel_seconds(matmuls, cpu, calls=3, warmup=1) < 3 * matmul_time + 0.01
    assert kernel_seconds(elementwise, cpu) == 0
    figures = efficiency("step", CallCost(flops=2e9, weight_bytes=1e8), seconds=0.5, peak_gflop_per_s=16.0,
                         kernel_s=0.25)
    assert figures["step_kernel_share"] == 0.5 and figures["step_kernel_efficiency"] == 0.5
    assert figures["step_kernel_ms"] == 250.0


def test_model_bench_quick_writes_efficiency_figures(tmp_path):
    out = tmp_path / "model.json"
    printed = bench("model", "--quick", "--nlayer", "1", "--sims", "2", "--iters", "1", "--json", str(out))
    numbers = json.loads(out.read_text())["numbers"]
    for name in ("nlayer1_expand", "nlayer1_train"):
        assert numbers[f"{name}_gflop"] > 0 and 0 < numbers[f"{name}_efficiency"] < 1
        assert 0 < numbers[f"{name}_kernel_share"] <= 1.05 and numbers[f"{name}_kernel_efficiency"] > 0
    assert "% of peak" in printed and "torch capability" in printed and "kernels, which run at" in printed


def test_random_tree_expands_node_k_at_call_k_from_an_existing_node():
    from unizero_mt.bench.search import random_tree

    tree = random_tree(roots=3, sims=6, actions=4, device=torch.device("cpu"))
    assert len(tree) == 6
    for k, (parent, action, node) in enumerate(tree, start=1):
        assert node.tolist() == [k] * 3
        assert all(0 <= p < k for p in parent.tolist()) and all(0 <= a < 4 for a in action.tolist())


@pytest.mark.slow
def test_step_ways_times_a_compiled_step_on_cpu():
    from unizero_mt.bench.step_capture import step_ways
    from unizero_mt.hydra_app import compose

    cfg = compose(["tasks=atari2", "+experiment=smoke", "env.num_envs=2", "search.num_simulations=4",
                   "train.device=cpu"])
    numbers = step_ways(cfg, torch.device("cpu"), ("eager", "cuda_graph", "compile"), repeats=1)
    assert numbers["step_roots"] == 4 and numbers["step_sims"] == 4
    assert numbers["step_eager_ms"] > 0 and numbers["step_compile_ms"] > 0 and numbers["step_compile_speedup"] > 0
    assert "step_cuda_graph_ms" not in numbers  # needs CUDA
