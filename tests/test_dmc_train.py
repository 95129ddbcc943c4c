"""End to end on real DMControl tasks at tiny size: sampled-search collection, train, eval, checkpoint, resume."""
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

pytest.importorskip("dm_control")

TINY = ["+experiment=smoke", "train.warmup_env_steps=8", "train.collect_steps_per_iter=4", "eval.episodes=1",
        "eval.max_episode_steps=4", "train.replay_ratio=0.25", "train.task_batch_size=2", "train.horizon=6",
        "train.td_steps=2", "search.infer_context=2", "search.num_sampled_actions=4", "logging.progress_interval_s=0",
        "train.reanalyze_freq=1", "train.reanalyze_batch_size=1"]


def train(run_dir: Path, *overrides: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "WANDB_MODE": "disabled"}
    return subprocess.run([sys.executable, "-m", "unizero_mt.train", *TINY, *overrides, f"hydra.run.dir={run_dir}"],
                          capture_output=True, text=True, timeout=300, env=env)


def test_single_task_cartpole_swingup_trains_evaluates_and_resumes(tmp_path):
    run = tmp_path / "run"
    steps = ["tasks=cartpole_swingup", "model=single", "train.checkpoint_interval=16", "eval.interval=16"]
    first = train(run, *steps, "train.env_steps=16")
    assert first.returncode == 0, first.stderr[-3000:]
    info = json.loads((run / "run.json").read_text())
    assert info["status"] == "done" and info["env_steps"] == {"cartpole_swingup": 16} and info["updates"] == 4
    assert "return/1000 mean=" in first.stdout
    losses = pd.read_csv(run / "metrics" / "train.csv")
    assert losses.loss_policy.notna().all() and np.isfinite(losses.loss_total).all()
    step = run / "checkpoints" / (run / "checkpoints" / "latest").read_text().strip()
    with np.load(step / "replay_0.npz") as replay:
        assert replay["frames"].shape[2:] == (5,) and replay["frames"].dtype == np.float32  # obs vectors
        assert replay["action_vectors"].shape[2:] == (1,) and replay["root_actions"].shape[2:] == (4, 1)
        assert np.abs(replay["action_vectors"]).max() <= 1 and replay["action_vectors"].any()

    second = train(run, *steps, "train.env_steps=32")
    assert second.returncode == 0, second.stderr[-3000:]
    assert "[resume] step_000000016" in second.stdout
    info = json.loads((run / "run.json").read_text())
    assert info["env_steps"]["cartpole_swingup"] == 32 and info["updates"] == 8
    assert len(pd.read_csv(run / "metrics" / "eval.csv")) == 2


def test_three_tasks_of_different_sizes_train_as_one_batch(tmp_path):
    run = tmp_path / "run"
    games = "tasks.games=[cartpole_swingup,reacher_easy,walker_walk]"  # obs 5, 6, 24; actions 1, 2, 6
    out = train(run, "tasks=dmc18", games, "train.env_steps=12", "train.checkpoint_interval=12", "eval.interval=12")
    assert out.returncode == 0, out.stderr[-3000:]
    evals = pd.read_csv(run / "metrics" / "eval.csv")
    assert sorted(evals.task) == ["cartpole_swingup", "reacher_easy", "walker_walk"]
    assert evals.return_mean.between(0, 1000).all()
