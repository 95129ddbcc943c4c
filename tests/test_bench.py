"""Every benchmark entry point runs end to end at tiny size and writes comparable JSON."""
import json
import re
import subprocess
import sys

import pytest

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
    assert {"split_sample_s", "split_targets_s", "split_forward_backward_s", "split_optimizer_s",
            "split_ema_s"} <= set(split)


def test_gpu_profile_code_path_runs_quick_on_cpu(tmp_path):
    out = tmp_path / "gpu.json"
    bench("gpu", "--quick", "--json", str(out))
    result = json.loads(out.read_text())
    numbers = result["numbers"]
    assert result["config"]["failed"] == []
    for key in ("collect_env_steps_per_s", "updates_per_s", "projected_collect_hours", "projected_train_hours",
                "tree_cpu_way_us_per_sim", "tree_accelerator_way_us_per_sim"):
        assert 0 < numbers[key] < float("inf"), key
    assert numbers["tree_accelerator_way_kernels_per_sim"] < numbers["tree_cpu_way_kernels_per_sim"]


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
