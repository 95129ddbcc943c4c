"""How a run ends when something stops it, and what it says: a full disk during a checkpoint or a metrics write,
Ctrl-C, a rerun that finds no complete checkpoint; and every run naming its folder, with a console copy in it."""
from __future__ import annotations

import csv
import errno
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from unizero_mt import run_files, train_state
from unizero_mt.hydra_app import compose
from unizero_mt.run_files import RunFolderError, RunWriteError
from unizero_mt.run_folder import RunFolder
from unizero_mt.train import train

TINY = ["tasks=atari2", "+experiment=smoke", "train.env_steps=40", "train.warmup_env_steps=16",
        "train.collect_steps_per_iter=4", "train.checkpoint_interval=16", "eval.interval=40", "eval.episodes=1",
        "eval.max_episode_steps=10", "train.task_batch_size=2", "train.horizon=4", "train.td_steps=2",
        "search.infer_context=2", "train.replay_ratio=0.25", "logging.progress_interval_s=0"]
ENV = {**os.environ, "OMP_NUM_THREADS": "1", "WANDB_MODE": "disabled"}


def status(run: Path) -> dict:
    return json.loads((run / "run.json").read_text())


def disk_full() -> OSError:
    return OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))


def test_a_full_disk_during_a_checkpoint_fails_in_one_line_and_keeps_the_previous_checkpoint(tmp_path, monkeypatch):
    run = tmp_path / "run"
    savez = train_state.np.savez

    def full_at_32(path, **arrays):
        if "step_000000032" in str(path):
            Path(path).write_bytes(b"PK\x03\x04 half a zip")  # what a write cut off leaves
            raise disk_full()
        savez(path, **arrays)

    monkeypatch.setattr(train_state.np, "savez", full_at_32)
    with pytest.raises(RunFolderError) as failed:
        train(compose(TINY), run)
    message = str(failed.value)
    assert isinstance(failed.value, RunWriteError) and "\n" not in message
    assert "replay_0.npz: could not be written (No space left on device)" in message
    assert "free there" in message and "step_000000032" in message
    info = status(run)
    assert info["status"] == "failed" and "No space left on device" in info["error"]
    folder = RunFolder(run)
    assert not list(folder.checkpoints.glob(".tmp-*"))  # the partial save is gone
    assert folder.latest_file.read_text() == "step_000000016" and folder.problem(folder.steps()[-1]) is None

    monkeypatch.setattr(train_state.np, "savez", savez)
    train(compose(TINY), run)  # resumable from the previous checkpoint
    assert status(run)["status"] == "done" and folder.latest_file.read_text() == "step_000000040"


def test_a_full_disk_during_a_metrics_write_fails_in_one_line_and_leaves_no_half_row(tmp_path, monkeypatch):
    run = tmp_path / "run"
    writer = run_files.csv.DictWriter

    class FullAfterHalfARow(writer):  # type: ignore[misc, valid-type]
        def writerows(self, rows):
            rows = list(rows)
            if str(getattr(self.writer_file, "name", "")).endswith("train.csv") and int(rows[0]["env_steps"]) >= 32:
                self.writer_file.write("7,32,Pong,0.")
                raise disk_full()
            return super().writerows(rows)

    def dict_writer(f, *args, **kwargs):
        made = FullAfterHalfARow(f, *args, **kwargs)
        made.writer_file = f
        return made

    monkeypatch.setattr(run_files.csv, "DictWriter", dict_writer)
    with pytest.raises(RunFolderError) as failed:
        train(compose(TINY), run)
    assert "\n" not in str(failed.value)
    assert str(failed.value).startswith(f"{run / 'metrics' / 'train.csv'}: could not be written (No space left")
    assert status(run)["status"] == "failed"
    text = (run / "metrics" / "train.csv").read_text()
    assert text.endswith("\n") and ",0.\n" not in text and "7,32,Pong,0." not in text
    assert max(int(r["env_steps"]) for r in csv.DictReader(text.splitlines())) == 24


CTRL_C_AT_24 = """
import os, signal, sys
from unizero_mt import train as t
owed = t.Trainer.train_owed
def then_ctrl_c(self):
    owed(self)
    if self.state.env_steps >= 24:
        os.kill(os.getpid(), signal.SIGINT)
t.Trainer.train_owed = then_ctrl_c
sys.argv = ["train", *sys.argv[1:]]
t.main()
"""


def test_ctrl_c_ends_in_one_line_with_status_cancelled_and_the_last_checkpoint_intact(tmp_path):
    """It also names the folder at the start and end, with the command that resumes it, and train.log has it."""
    run = tmp_path / "run"
    out = subprocess.run([sys.executable, "-c", CTRL_C_AT_24, *TINY, f"hydra.run.dir={run}"], capture_output=True,
                         text=True, timeout=600, env=ENV)
    assert out.returncode == 130, out.stderr[-3000:]
    (line,) = [line for line in out.stderr.splitlines() if not line.startswith("warning:")]
    resume = f"python -m unizero_mt.train {' '.join(TINY)} hydra.run.dir={run}"
    assert line == f"[run] cancelled: {run}; last checkpoint step_000000016 (Ctrl-C writes none); resume it with: " \
                   f"{resume}"
    assert out.stdout.splitlines()[0] == f"[run] {run}: starts; resume it with: {resume}"
    assert status(run)["status"] == "cancelled"
    folder = RunFolder(run)
    assert folder.latest_file.read_text() == "step_000000016" and folder.problem(folder.steps()[-1]) is None
    log = (run / "train.log").read_text()
    assert f"[run] {run}: starts" in log and "[setup] atari2" in log and line in log

    resumed = subprocess.run([sys.executable, "-m", "unizero_mt.train", *TINY, f"hydra.run.dir={run}"],
                             capture_output=True, text=True, timeout=600, env=ENV)
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    assert "[resume] step_000000016" in resumed.stdout and f"[run] done: {run}" in resumed.stdout
    assert (run / "train.log").read_text().startswith(log)  # the resume appends


def test_a_rerun_that_finds_no_complete_checkpoint_says_it_starts_over(tmp_path, capsys):
    """What a kill -9 during the first save leaves: the save's temporary folder, run.json and metrics rows."""
    run = tmp_path / "run"
    train(compose([*TINY, "train.env_steps=16"]), run)
    checkpoints = run / "checkpoints"
    (checkpoints / "step_000000016").rename(checkpoints / ".tmp-step_000000016-1")
    (checkpoints / "latest").unlink()
    capsys.readouterr()
    train(compose([*TINY, "train.env_steps=16"]), run)
    err = capsys.readouterr().err
    assert (f"warning: {checkpoints}: only a save cut off before it was complete (.tmp-step_000000016-1), no "
            "complete checkpoint to resume from: the run starts over from 0 env steps") in err
    rows = list(csv.DictReader(open(run / "metrics" / "train.csv")))
    assert [r["env_steps"] for r in rows if r["task"] == "all"] == ["16"]  # the first start's rows went


def test_a_local_sweep_run_keeps_its_console_in_train_log(tmp_path):
    sweep = tmp_path / "sweep"
    out = subprocess.run([sys.executable, "-m", "launch.sweep", "--suite", "atari2", "--nlayers", "1", "--backend",
                          "local", "--sweep-dir", str(sweep), "--", *TINY[1:], "train.env_steps=16"],
                         capture_output=True, text=True, timeout=600, env=ENV)
    assert out.returncode == 0, out.stderr[-3000:]
    log = (sweep / "runs" / "nl1_s0" / "train.log").read_text()
    assert f"[run] {sweep / 'runs' / 'nl1_s0'}: starts" in log and "[checkpoint] step_000000016" in log
    assert f"[run] done: {sweep / 'runs' / 'nl1_s0'}" in log
