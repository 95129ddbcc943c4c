"""The CPU learning check (docs/learning.md): multitask training beats random on MinAtar.

About 35 minutes on 2 cores, so it only runs with `pytest -m slow`.
"""
import os
import subprocess
import sys

import pandas as pd
import pytest

from unizero_mt.tasks.registry import GAMES


@pytest.mark.slow
def test_multitask_training_beats_random_on_two_minatar_games(tmp_path):
    run = tmp_path / "run"
    env = {**os.environ, "OMP_NUM_THREADS": "1", "WANDB_MODE": "disabled"}
    out = subprocess.run([sys.executable, "-m", "unizero_mt.train", "+experiment=minatar_cpu", f"hydra.run.dir={run}"],
                         capture_output=True, text=True, timeout=3 * 3600, env=env)
    assert out.returncode == 0, out.stderr[-3000:]
    evals = pd.read_csv(run / "metrics" / "eval.csv")
    final = evals[evals.env_steps == evals.env_steps.max()].set_index("task")["return_mean"]
    for game, ret in final.items():
        assert ret > 2 * GAMES[game].random_score, f"{game}: {ret} vs random {GAMES[game].random_score}"
