"""End to end on real Atari games at tiny size: collect -> train -> eval -> checkpoint -> resume."""
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd

TINY = ["tasks=atari2", "+experiment=smoke", "train.env_steps=40", "train.warmup_env_steps=16",
        "train.collect_steps_per_iter=4", "train.checkpoint_interval=16", "eval.interval=40",
        "eval.episodes=1", "eval.max_episode_steps=10", "train.replay_ratio=0.25", "train.task_batch_size=2",
        "logging.progress_interval_s=0", "train.reanalyze_freq=0.5",
        "train.reanalyze_batch_size=1"]


def train(run_dir: Path, *overrides: str, **kwargs) -> subprocess.CompletedProcess:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "WANDB_MODE": "disabled"}
    return subprocess.run([sys.executable, "-m", "unizero_mt.train", *TINY, *overrides, f"hydra.run.dir={run_dir}"],
                          capture_output=True, text=True, timeout=600, env=env, **kwargs)


def test_collect_train_eval_checkpoint_then_resume_continues(tmp_path):
    run = tmp_path / "run"
    first = train(run)
    assert first.returncode == 0, first.stderr[-3000:]
    info = json.loads((run / "run.json").read_text())
    assert info["status"] == "done" and info["env_steps"] == {"Pong": 40, "Boxing": 40}
    assert info["updates"] == 10  # 0.25 updates per env step of each task
    evals = pd.read_csv(run / "metrics" / "eval.csv")
    assert sorted(evals.task) == ["Boxing", "Pong"] and set(evals.env_steps) == {40}
    losses = pd.read_csv(run / "metrics" / "train.csv")
    assert {"Pong", "Boxing", "all"} <= set(losses.task) and losses.loss_total.notna().all()
    assert (run / "checkpoints" / "latest").read_text().startswith("step_")
    assert "(train.precision=auto): " in first.stdout.split("[setup] precision ", 1)[1]  # the choice and why
    for line in ("[update] 2 updates (skipped 0) in ", "[eval] 2 episodes in ", "[checkpoint] step_000000040: "):
        assert line in first.stdout, line  # no silent phase: each ends with its time (progress_interval_s=0)

    second = train(run, "train.env_steps=80", "eval.interval=40")
    assert second.returncode == 0, second.stderr[-3000:]
    assert "[resume] step_000000040" in second.stdout
    info = json.loads((run / "run.json").read_text())
    assert info["env_steps"]["Pong"] == 80 and info["updates"] == 20
    evals = pd.read_csv(run / "metrics" / "eval.csv")
    assert sorted(set(evals.env_steps)) == [40, 80] and len(evals) == 4

    third = train(run, "train.env_steps=80", "eval.interval=40")  # already finished: nothing to add
    assert third.returncode == 0, third.stderr[-3000:]
    assert "[eval]" not in third.stdout
    assert pd.read_csv(run / "metrics" / "eval.csv").equals(evals)


def test_sigkill_mid_run_resumes_from_last_checkpoint(tmp_path):
    run = tmp_path / "run"
    env = {**os.environ, "OMP_NUM_THREADS": "1", "WANDB_MODE": "disabled"}
    args = [sys.executable, "-m", "unizero_mt.train", *TINY, "train.env_steps=400", "eval.interval=400",
            f"hydra.run.dir={run}"]
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env)
    latest = run / "checkpoints" / "latest"
    deadline = time.time() + 300
    while not latest.exists() and time.time() < deadline and proc.poll() is None:
        time.sleep(0.2)
    assert latest.exists(), "no checkpoint was written"
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    saved = int(latest.read_text().split("_")[1])
    resumed = train(run, "train.env_steps=64")
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    assert f"[resume] step_{saved:09d}" in resumed.stdout
    info = json.loads((run / "run.json").read_text())
    assert info["status"] == "done" and info["env_steps"]["Pong"] == max(64, saved)


def test_wandb_offline_logs_without_network(tmp_path):
    run = tmp_path / "run"
    out = train(run, "train.env_steps=24", "eval.interval=24", "logging.wandb=offline")
    assert out.returncode == 0, out.stderr[-3000:]
    assert list((run / "wandb").glob("offline-run-*")), "wandb wrote no offline run"


def test_evaluation_cut_off_by_a_signal_is_redone_on_resume(tmp_path):
    """A signal during the evaluation at 32 saves a checkpoint at 32 whose eval rows never got written;
    the resumed run must evaluate at 32 again, not skip ahead to the next multiple of eval.interval."""
    import shutil

    run = tmp_path / "run"
    first = train(run, "eval.interval=16")
    assert first.returncode == 0, first.stderr[-3000:]
    evals = pd.read_csv(run / "metrics" / "eval.csv")
    assert sorted(set(evals.env_steps)) == [16, 32, 40]
    shutil.rmtree(run / "checkpoints" / "step_000000040")
    (run / "checkpoints" / "latest").write_text("step_000000032")
    evals[evals.env_steps < 32].to_csv(run / "metrics" / "eval.csv", index=False)
    resumed = train(run, "eval.interval=16")
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    assert "[resume] step_000000032" in resumed.stdout
    assert sorted(set(pd.read_csv(run / "metrics" / "eval.csv").env_steps)) == [16, 32, 40]
