"""Data-parallel training with 2 gloo processes on CPU (torchrun), on real Atari games."""
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from unizero_mt.distributed import Dist, split_tasks
from unizero_mt.learn.learner import Learner

from dist_update import setup, snapshot

ROOT = Path(__file__).resolve().parents[1]


def test_split_tasks_is_a_partition():
    for world in (1, 2, 3):
        blocks = [split_tasks(8, Dist(rank=r, world=world)) for r in range(world)]
        assert sorted(k for b in blocks for k in b) == list(range(8))
        assert max(map(len, blocks)) - min(map(len, blocks)) <= 1


def test_two_gloo_ranks_keep_identical_weights_and_collect_only_their_tasks(tmp_path):
    run = tmp_path / "run"
    env = {**os.environ, "OMP_NUM_THREADS": "1", "WANDB_MODE": "disabled"}
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node=2",
           "-m", "unizero_mt.train", "tasks=atari2", "+experiment=smoke", "train.env_steps=32",
           "train.warmup_env_steps=16", "train.collect_steps_per_iter=2", "train.checkpoint_interval=32",
           "eval.interval=32", "eval.episodes=1", "eval.max_episode_steps=5", "train.replay_ratio=0.25",
           "train.task_batch_size=2", f"hydra.run.dir={run}"]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=600, env=env)
    assert out.returncode == 0, out.stderr[-4000:]
    ckpt = run / "checkpoints" / (run / "checkpoints" / "latest").read_text()
    ranks = [torch.load(ckpt / f"rank_{r}.pt", weights_only=False) for r in range(2)]
    assert ranks[0]["tasks"] == ["Pong"] and ranks[1]["tasks"] == ["Boxing"]
    assert set(ranks[0]["collected"]) == {"Pong"} and set(ranks[1]["collected"]) == {"Boxing"}
    assert ranks[0]["weights_sha1"] == ranks[1]["weights_sha1"]
    state = torch.load(ckpt / "state.pt", weights_only=False)
    assert state["learner"]["updates"] == 8
    evals = (run / "metrics" / "eval.csv").read_text()
    assert "Pong" in evals and "Boxing" in evals


def test_ranks_that_start_a_second_apart_name_the_same_run_folder(tmp_path):
    """conf/config.yaml names the folder with a per-second time; each rank resolves it, so they must agree."""
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(ROOT)}
    env.pop("UNIZERO_MT_RUN_STAMP", None)
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node=2",
           str(ROOT / "tests" / "dist_run_dir.py"), str(tmp_path)]
    run = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=env)
    assert run.returncode == 0, run.stderr[-4000:]
    folders = [(tmp_path / f"rank_{r}.txt").read_text() for r in range(2)]
    assert folders[0] == folders[1] and folders[0].startswith("runs/atari2/nl12_s0_"), folders


@pytest.mark.parametrize("grad_clip", [1e9, 1e-3])  # never clipped; always clipped
def test_one_update_on_two_ranks_equals_one_single_process_update(tmp_path, grad_clip):
    out = tmp_path / "ranks.pt"
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(ROOT)}
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node=2",
           str(ROOT / "tests" / "dist_update.py"), str(out), str(grad_clip)]
    run = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=env)
    assert run.returncode == 0, run.stderr[-4000:]
    ranks = torch.load(out)
    cfg, model, legal, batch = setup(grad_clip)  # tasks 0, 1 on rank 0 and task 2 on rank 1: uneven
    single = Learner(model, cfg, legal).update(batch)
    assert ranks["grad_norm"] == pytest.approx(single.grad_norm, rel=1e-5)
    assert (single.grad_norm > grad_clip) == (grad_clip < 1)
    expected = snapshot(model)
    assert expected.keys() == ranks["model"].keys()
    for name, value in expected.items():
        torch.testing.assert_close(ranks["model"][name], value, rtol=1e-4, atol=1e-7, msg=name)
