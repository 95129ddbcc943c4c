"""Data-parallel training with 2 gloo processes on CPU (torchrun), on real Atari games."""
import os
import subprocess
import sys

import torch

from unizero_mt.distributed import Dist, split_tasks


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
