import os
import subprocess
import sys
from pathlib import Path

import pytest

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")
os.environ.setdefault("WANDB_MODE", "disabled")

import torch  # noqa: E402

from unizero_mt.tasks.dmc import use_no_gl  # noqa: E402

use_no_gl()  # before any test imports dm_control: no GL at all (EGL crashes beside triton)

torch.set_num_threads(1)

# The study preset shrunk to seconds per run (2 envs, 2 simulations, 40 env steps per game).
STUDY_TINY = ["model.latent_dim=32", "model.nhead=2", "model.encoder_channels=8", "model.head_hidden=32",
              "env.num_envs=2", "search.num_simulations=2", "train.env_steps=40", "train.warmup_env_steps=16",
              "train.collect_steps_per_iter=4", "train.checkpoint_interval=40", "eval.interval=20",
              "eval.episodes=1", "eval.max_episode_steps=10", "train.task_batch_size=2",
              "train.buffer_capacity=200", "logging.progress_interval_s=0"]
STUDY_SMOKE_ARGS = ["--suite", "minatar2", "--multitask-nlayers", "1", "--single-task-nlayer", "1",
                    "--seeds", "0", "1"]


@pytest.fixture(scope="session")
def study_smoke(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A real `launch.study run` at smoke size: multitask on 2 MinAtar games and each game alone, 2 seeds."""
    sweep = tmp_path_factory.mktemp("study") / "sweep"
    env = {**os.environ, "OMP_NUM_THREADS": "1", "WANDB_MODE": "disabled"}
    out = subprocess.run([sys.executable, "-m", "launch.study", "run", "--sweep-dir", str(sweep), *STUDY_SMOKE_ARGS,
                          "--", *STUDY_TINY], capture_output=True, text=True, timeout=1200, env=env)
    assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-3000:]
    return sweep
