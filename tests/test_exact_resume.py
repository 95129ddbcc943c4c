"""A stopped or killed run, resumed, writes the metrics the uninterrupted run writes, bit for bit (CPU, fp32).

Each case trains uninterrupted to 48 env steps per task, and again in a second folder: stopped at 32
(``train.env_steps=32``), rerun towards 48 and killed after the update phase at 40 (past the checkpoint at
32, so train.csv holds rows the next resume must drop and write again), rerun to 48. A difference at
either resume would carry through to the end: train.csv and eval.csv must be equal as text, except
eval.csv's wall_time_s. One case per env family and world model; the default run keeps one per family,
the rest are ``slow``.
"""
from __future__ import annotations

import csv
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from unizero_mt.hydra_app import compose
from unizero_mt.train import Trainer, train

STEPS = ["train.env_steps=48", "train.checkpoint_interval=16", "eval.interval=16"]
# 2 envs x 4 steps = 8 env steps per collect phase; reanalysis every second phase; every run ends evaluated.
BASE = ["+experiment=smoke", "env.num_envs=2", "train.warmup_env_steps=8", "train.collect_steps_per_iter=4",
        "train.replay_ratio=0.25", "train.task_batch_size=2", "train.horizon=4", "train.td_steps=2",
        "train.reanalyze_freq=0.5", "train.reanalyze_batch_size=1", "train.precision=fp32", "train.cpu_threads=1",
        "eval.episodes=2", "eval.max_episode_steps=6", "search.num_sampled_actions=3", "logging.progress_interval_s=0"]
KINDS = {"unizero": [],
         "muzero": ["model.kind=muzero", "model.ssl_proj_dim=16", "model.ssl_pred_dim=8"]}
FAMILIES = {
    "atari": ["tasks=atari2"],
    "minatar": ["tasks=minatar2"],
    "dmc": ["tasks=dmc3"],
    # memory_length 1: 17-step episodes, which UniZero's window and context must hold; one env, so that
    # its 48 steps per slot hold windows of 17 + 2 steps early enough
    "visual_match": ["tasks=visual_match", "env.memory_length=1", "env.num_envs=1", "train.buffer_capacity=400"],
}
FAST = {("atari", "unizero"), ("minatar", "muzero"), ("dmc", "unizero"), ("visual_match", "muzero")}


class Killed(BaseException):
    """Stands for a kill -9 in this process: nothing after it runs but the folder lock's release."""


def overrides(family: str, kind: str) -> list[str]:
    """UniZero's context: 2 steps, or VisualMatch's whole episode; MuZero searches from the root alone."""
    context = ([] if kind == "muzero" else ["search.infer_context=16", "train.horizon=17"] if family == "visual_match"
               else ["search.infer_context=2"])
    return [*BASE, *FAMILIES[family], *KINDS[kind], *context]


def metrics(run: Path) -> dict[str, list[dict[str, str]]]:
    """train.csv and eval.csv as text rows, without the wall time."""
    out = {}
    for name in ("train.csv", "eval.csv"):
        with open(run / "metrics" / name) as f:
            out[name] = [{k: v for k, v in row.items() if k != "wall_time_s"} for row in csv.DictReader(f)]
    return out


def run_killed_after(monkeypatch, run: Path, args: list[str], env_steps: int) -> None:
    """Train, dying right after the update phase that ends at ``env_steps`` has logged its rows."""
    owed = Trainer.train_owed

    def then_die(self: Trainer) -> None:
        owed(self)
        if self.state.env_steps >= env_steps:
            raise Killed

    monkeypatch.setattr(Trainer, "train_owed", then_die)
    with pytest.raises(Killed):
        train(compose([*args, *STEPS]), run)
    monkeypatch.setattr(Trainer, "train_owed", owed)


def check_resume_is_exact(tmp_path: Path, monkeypatch, capsys, args: list[str]) -> None:
    train(compose([*args, *STEPS]), tmp_path / "whole")
    whole = metrics(tmp_path / "whole")
    assert len({r["update"] for r in whole["train.csv"]}) >= 5 and len(whole["eval.csv"]) >= 3

    run = tmp_path / "resumed"
    train(compose([*args, *STEPS, "train.env_steps=32"]), run)
    capsys.readouterr()
    run_killed_after(monkeypatch, run, args, 40)
    assert max(int(r["env_steps"]) for r in metrics(run)["train.csv"]) == 40  # rows past the checkpoint at 32
    train(compose([*args, *STEPS]), run)
    resumed = capsys.readouterr()
    assert resumed.out.count("[resume] step_000000032") == 2 and "bit for bit" not in resumed.err, resumed.err
    assert metrics(run) == whole


CASES = [pytest.param(family, kind, marks=() if (family, kind) in FAST else pytest.mark.slow, id=f"{family}-{kind}")
         for family in FAMILIES for kind in KINDS]


@pytest.mark.parametrize(("family", "kind"), CASES)
def test_stopped_and_killed_runs_resume_to_the_uninterrupted_metrics(tmp_path, monkeypatch, capsys, family, kind):
    if family == "minatar":
        pytest.importorskip("minatar")
    if family == "dmc":
        pytest.importorskip("dm_control")
    check_resume_is_exact(tmp_path, monkeypatch, capsys, overrides(family, kind))


KILL_AT_40 = """
import os, signal, sys
from unizero_mt import train as t
owed = t.Trainer.train_owed
def then_die(self):
    owed(self)
    if self.state.env_steps >= 40:
        os.kill(os.getpid(), signal.SIGKILL)
t.Trainer.train_owed = then_die
sys.argv = ["train", *sys.argv[1:]]
t.main()
"""


def test_a_run_killed_with_sigkill_resumes_to_the_uninterrupted_metrics(tmp_path):
    """The real thing, once: SIGKILL leaves the lock, run.json 'running' and rows past the checkpoint."""
    args = [*overrides("atari", "unizero"), *STEPS]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "WANDB_MODE": "disabled"}
    killed = subprocess.run([sys.executable, "-c", KILL_AT_40, *args, f"hydra.run.dir={tmp_path / 'killed'}"],
                            capture_output=True, text=True, timeout=600, env=env)
    assert killed.returncode == -signal.SIGKILL, killed.stderr[-2000:]
    resumed = subprocess.run([sys.executable, "-m", "unizero_mt.train", *args, f"hydra.run.dir={tmp_path / 'killed'}"],
                             capture_output=True, text=True, timeout=600, env=env)
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    assert "[resume] step_000000032" in resumed.stdout and "bit for bit" not in resumed.stderr, resumed.stderr
    train(compose(args), tmp_path / "whole")
    assert metrics(tmp_path / "killed") == metrics(tmp_path / "whole")


def test_a_resume_that_cannot_be_exact_says_why():
    """A longer train.env_steps moves a run-fraction LR schedule under updates already done; a stop inside a
    collect phase, an evaluation off the grid and a precision change each break exactness too."""
    from omegaconf import OmegaConf

    from unizero_mt.resume_exactness import resume_differences

    atari = [*overrides("atari", "unizero"), *STEPS]

    def saved(*extra: str) -> dict:
        return OmegaConf.to_container(OmegaConf.structured(compose([*atari, *extra])), enum_to_str=True)

    stepped = ["train.lr_schedule=steps", "train.env_steps=32"]
    cfg = compose([*atari, "train.lr_schedule=steps"])
    (reason,) = resume_differences(saved(*stepped), cfg, 32, 8, [16, 32])
    assert "train.env_steps 32 -> 48" in reason and "[4, 6] to [6, 9]" in reason and "not bit for bit" in reason
    assert resume_differences(saved(*stepped), cfg, 32, 4, [16, 32]) == []  # no update done yet saw the moved rate
    whole = compose(atari)
    assert resume_differences(saved("train.env_steps=32"), whole, 32, 8, [16, 32]) == []  # constant: exact
    assert "inside a collect phase of 8" in resume_differences(saved(), whole, 36, 8, [16])[0]
    assert "off the eval.interval=16 grid" in resume_differences(saved(), whole, 40, 8, [16, 32, 40])[0]
    assert "train.precision 'fp32' -> 'auto'" in resume_differences(
        saved(), compose([*atari, "train.precision=auto"]), 32, 8, [16, 32])[0]


def test_an_env_that_does_not_replay_to_its_saved_state_is_named(monkeypatch):
    """Rebuilt from its seed and its logged calls, an env must show the saved observations; one that does not
    (here: rebuilt with another seed, as a non-deterministic env would behave) is named, and the rest restore."""
    import numpy as np
    import torch

    from unizero_mt import collect
    from unizero_mt.run_setup import build_model, legal_actions

    cfg = compose([*overrides("visual_match", "muzero"), "env.num_envs=4"])
    legal = legal_actions(cfg, torch.device("cpu"))
    model = build_model(cfg, legal)
    actor = collect.Actor(model, cfg, legal, 4, training=True, seed=3)
    generator = torch.Generator().manual_seed(0)
    for _ in range(30):  # past the end of a 17-step episode: an env reset inside the log
        out, latents = actor.search(generator)
        actor.step(out, latents)
    saved = actor.state_dict()
    restored = collect.Actor(model, cfg, legal, 4, training=True, seed=99)
    assert restored.load_state_dict(saved) == []
    assert np.array_equal(restored.envs[0].grid, actor.envs[0].grid) and restored.envs[0].steps.tolist() == \
        actor.envs[0].steps.tolist()

    make = collect.make_envs
    monkeypatch.setattr(collect, "make_envs", lambda *args, seed, **kwargs: make(*args, seed=seed + 1, **kwargs))
    assert collect.Actor(model, cfg, legal, 4, training=True, seed=3).load_state_dict(saved) == ["VisualMatch"]
