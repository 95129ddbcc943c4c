"""The VisualMatch comparison launcher: its grid and run names, its budgets, and its summary."""
from pathlib import Path

import pytest
from omegaconf import OmegaConf

from launch import visual_match as vm


def test_grid_names_the_kind_and_orders_longest_memory_first(tmp_path: Path):
    args, overrides = vm.parse_args(["run", "--sweep-dir", str(tmp_path), "--kinds", "unizero", "--seeds", "0", "1",
                                     "--memory-lengths", "1", "20", "--env-steps", "500", "--", "eval.episodes=4"])
    _, jobs = vm.entries(args, overrides)
    assert [j.name for j in jobs] == ["nl2_kind-unizero_memory_length-20_s0", "nl2_kind-unizero_memory_length-20_s1",
                                      "nl2_kind-unizero_memory_length-1_s0", "nl2_kind-unizero_memory_length-1_s1"]
    assert all(Path(j.run_dir).name == j.name and j.grid["model.kind"] == "unizero" for j in jobs)
    assert {"+experiment=visual_match", "train.env_steps=500", "env.memory_length=20", "eval.episodes=4"} <= set(
        jobs[0].overrides)


def test_cpu_budget_gives_both_kinds_the_same_sizing_and_paper_budget_adds_none(tmp_path: Path):
    args, overrides = vm.parse_args(["run", "--sweep-dir", str(tmp_path), "--memory-lengths", "1"])
    _, jobs = vm.entries(args, overrides)
    assert sorted(j.grid["model.kind"] for j in jobs) == ["muzero", "muzero", "unizero", "unizero"]
    for job in jobs:
        assert {"train.env_steps=10000", "train.task_batch_size=16", "search.num_simulations=16"} <= set(job.overrides)
    args, overrides = vm.parse_args(["run", "--sweep-dir", str(tmp_path), "--budget", "paper", "--", "eval.episodes=8"])
    _, jobs = vm.entries(args, overrides)
    assert all("train.env_steps=200000" in j.overrides and "eval.episodes=8" in j.overrides for j in jobs)
    assert not any(o.startswith("train.task_batch_size") for j in jobs for o in j.overrides)


def test_wilson_interval():
    low, high = vm.wilson(32, 32)
    assert 0.89 < low < 0.9 and high == pytest.approx(1.0)
    low, high = vm.wilson(16, 32)
    assert low < 0.5 < high and high - 0.5 == pytest.approx(0.5 - low)


def test_summary_pools_the_last_evaluation_over_seeds(tmp_path: Path):
    for seed, last in ((0, 0.75), (1, 0.25)):
        run = tmp_path / "runs" / f"nl2_kind-unizero_memory_length-1_s{seed}"
        (run / "metrics").mkdir(parents=True)
        OmegaConf.save(OmegaConf.create({"model": {}, "env": {"memory_length": 1}, "train": {"seed": seed}}),
                       run / "config.yaml")
        (run / "metrics" / "eval.csv").write_text(
            "env_steps,task,return_mean,return_std,episodes,normalized_score,updates,wall_time_s\n"
            f"500,VisualMatch,0.0,0.0,4,nan,10,5.0\n1000,VisualMatch,{last},0.4,4,nan,20,10.0\n")
    text = vm.summary(tmp_path).read_text()
    # last eval: 3 + 1 of 8 episodes; the last 2 evals: the same 4 of 16; 4/16 has a Wilson interval around 1/3
    assert "| unizero | 1 | 1000/1000 | 2 | 0.75 / 0.25 | 0.50 (8) | [0.22, 0.78] | 0.25 (16) | [0.10, 0.49] | no |" in text
    assert (tmp_path / "success_vs_memory.png").is_file() and (tmp_path / "success_vs_steps.png").is_file()
