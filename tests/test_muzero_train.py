"""MuZero w/ SSL end to end at tiny size, multitask and single-task, on Atari, MinAtar and DMControl; resume."""
import json
from pathlib import Path

import pandas as pd
import pytest

from unizero_mt.config import ModelKind, Optimizer, TargetUpdate
from unizero_mt.hydra_app import compose
from unizero_mt.train import train

TINY = ["+experiment=smoke", "model.kind=muzero", "model.ssl_proj_dim=16", "model.ssl_pred_dim=8",
        "train.env_steps=16", "train.warmup_env_steps=8", "train.collect_steps_per_iter=4",
        "train.checkpoint_interval=16", "eval.interval=16", "eval.episodes=1", "eval.max_episode_steps=4",
        "train.replay_ratio=0.25", "train.task_batch_size=2", "train.horizon=4", "train.td_steps=2",
        "search.num_sampled_actions=4", "logging.progress_interval_s=0"]
SUITES = {"atari": ("tasks=atari2", "tasks=pong"), "minatar": ("tasks=minatar2", "tasks=minatar_breakout"),
          "dmc": ("tasks=dmc3", "tasks=cartpole_swingup")}


def run(folder: Path, *overrides: str) -> dict:
    train(compose([*TINY, *overrides]), folder)
    return json.loads((folder / "run.json").read_text())


@pytest.mark.parametrize("mode", ["multitask", "single"])
@pytest.mark.parametrize("suite", sorted(SUITES))
def test_muzero_trains_and_evaluates_end_to_end(tmp_path, suite, mode):
    if suite == "dmc":
        pytest.importorskip("dm_control")
    tasks = SUITES[suite][0 if mode == "multitask" else 1]
    extra = [tasks] if mode == "multitask" else [tasks, "model=single", "train.task_batch_size=2"]
    info = run(tmp_path / "run", *extra)
    assert info["status"] == "done" and info["model_kind"] == "muzero" and info["updates"] == 4
    evals = pd.read_csv(tmp_path / "run" / "metrics" / "eval.csv")
    assert set(evals.task) == set(info["games"]) and evals.return_mean.notna().all()
    losses = pd.read_csv(tmp_path / "run" / "metrics" / "train.csv")
    assert losses.loss_total.notna().all() and losses.loss_latent.between(-1, 1).all()  # the SSL term is a -cosine


def test_muzero_resumes_and_continues(tmp_path):
    folder = tmp_path / "run"
    run(folder, "tasks=minatar2")
    info = run(folder, "tasks=minatar2", "train.env_steps=32")
    assert info["status"] == "done" and info["env_steps"]["MinAtarBreakout"] == 32 and info["updates"] == 8
    assert sorted(set(pd.read_csv(folder / "metrics" / "eval.csv").env_steps)) == [16, 32]


def test_model_kind_brings_its_preset_and_the_command_line_still_wins():
    cfg = compose(["tasks=minatar2", "model.kind=muzero", "train.lr=0.05"])
    tc = cfg.train
    assert cfg.model.kind is ModelKind.muzero and tc.optimizer is Optimizer.sgd and tc.lr == 0.05
    assert (tc.target, tc.hard_update_interval, tc.latent_coef, tc.value_coef, tc.entropy_coef) == (
        TargetUpdate.hard, 100, 2.0, 0.25, 0.0)
    assert cfg.search.infer_context == 0 and tc.reanalyze_freq == 0 and tc.task_batch_size == 32
    single = compose(["tasks=pong", "model=single", "model.kind=muzero"])
    assert single.train.task_batch_size == 256 and single.train.lr == 0.2
    assert compose(["tasks=pong", "model=single"]).train.task_batch_size == 64  # UniZero unchanged
