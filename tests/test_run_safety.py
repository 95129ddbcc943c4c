"""Run folders that nothing destroys: the lock, refused starts, resume checks, divergence, memory, clear errors.

Each test starts from a finished tiny run (checkpoints at 32 and 40 env steps, an evaluation at 40) and does
to it what a user might; refusals must leave every file as it was.
"""
import math
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest
import torch
from test_train import TINY, train

from analysis import scores, tsne
from launch import status
from unizero_mt.config import ConfigError
from unizero_mt.run_files import RunFolderError, find_run_dirs, read_json
from unizero_mt.run_lock import RunInUse

ENV = {**os.environ, "OMP_NUM_THREADS": "1", "WANDB_MODE": "disabled"}


def train_here(run: Path, *overrides: str) -> dict:
    """``train`` in this process (a refusal costs no interpreter start)."""
    from unizero_mt.hydra_app import compose
    from unizero_mt.train import train as train_in_process

    return train_in_process(compose([*TINY, *overrides]), run)


def snapshot(run: Path) -> dict[str, bytes]:
    return {str(p.relative_to(run)): p.read_bytes() for p in sorted(run.rglob("*")) if p.is_file()
            and p.name != "run.lock"}


@pytest.fixture(scope="module")
def finished(tmp_path_factory) -> Path:
    run = tmp_path_factory.mktemp("finished") / "run"
    train_here(run)
    assert sorted(p.name for p in (run / "checkpoints").iterdir()) == ["latest", "step_000000032", "step_000000040"]
    return run


@pytest.fixture
def run(finished, tmp_path) -> Path:
    return Path(shutil.copytree(finished, tmp_path / "run"))


def test_case1_a_second_process_is_refused_naming_the_holder_and_a_killed_holders_lock_is_taken_over(run, capsys):
    first = subprocess.Popen([sys.executable, "-m", "unizero_mt.train", *TINY, "train.env_steps=400",
                              "eval.interval=400", f"hydra.run.dir={run}"], env=ENV, stdout=subprocess.DEVNULL,
                             stderr=subprocess.DEVNULL)
    try:
        deadline = time.time() + 60
        while time.time() < deadline and read_json(run / "run.lock").get("pid") != first.pid:
            time.sleep(0.1)
        holder = read_json(run / "run.lock")
        with pytest.raises(RunInUse) as refused:  # this test's process is the second one
            train_here(run, "train.env_steps=400", "eval.interval=400")
        assert str(refused.value) == (f"{run}: in use by pid {first.pid} on host {os.uname().nodename} (since "
                                      f"{holder['started']}); wait for it to end or stop it (lock file "
                                      f"{run / 'run.lock'})")
    finally:
        first.send_signal(signal.SIGKILL)
        first.wait()
    assert [r["state"] for r in status.collect_rows(run)] == ["interrupted"]  # run.json says running, nobody does
    saved = int((run / "checkpoints" / "latest").read_text().split("_")[1])
    capsys.readouterr()
    train_here(run, f"train.env_steps={saved + 8}", "eval.interval=400")
    assert f"taking over the lock left by pid {first.pid}" in capsys.readouterr().err
    assert read_json(run / "run.json")["status"] == "done"
    evals = pd.read_csv(run / "metrics" / "eval.csv")
    assert not evals.duplicated(["env_steps", "task"]).any()
    assert pd.read_csv(run / "metrics" / "train.csv")["update"].is_monotonic_increasing


def test_case1_analysis_refuses_a_folder_two_processes_wrote(run):
    from analysis.runs import load_runs

    path = run / "metrics" / "eval.csv"
    path.write_text(path.read_text() + "".join(path.read_text().splitlines(keepends=True)[1:]))
    with pytest.raises(RunFolderError, match=r"eval.csv: 4 rows repeat an \(env_steps, task\), e.g. \(40, "):
        load_runs(run)


def test_case2_a_run_is_never_restarted_over(run, capsys):
    before = snapshot(run)
    with pytest.raises(RunFolderError, match=rf"{run}: holds a run .* set train.overwrite=true"):
        train_here(run, "train.resume=false")
    assert snapshot(run) == before

    (run / "checkpoints" / "latest").unlink()
    train_here(run, "train.env_steps=48")
    err = capsys.readouterr()
    assert "checkpoints/latest is missing; resuming from the newest complete checkpoint, step_000000040" in err.err
    assert "[resume] step_000000040: 40 env steps/task" in err.out
    assert sorted(p.name for p in (run / "checkpoints").glob("step_*")) == ["step_000000040", "step_000000048"]
    assert pd.read_csv(run / "metrics" / "train.csv")["update"].is_monotonic_increasing

    (run / "checkpoints" / "latest").write_text("step_0000000zz\n")
    train_here(run, "train.env_steps=56")
    out = capsys.readouterr()
    assert "names 'step_0000000zz', which is not a checkpoint" in out.err and "[resume] step_000000048" in out.out

    train_here(run, "train.resume=false", "train.overwrite=true", "train.env_steps=24", "eval.interval=24")
    moved = list((run / "overwritten").iterdir())
    assert len(moved) == 1 and read_json(moved[0] / "run.json")["env_steps"]["Pong"] == 56
    assert (moved[0] / "checkpoints" / "step_000000056" / "state.pt").is_file()
    assert read_json(run / "run.json")["env_steps"]["Pong"] == 24
    assert set(pd.read_csv(run / "metrics" / "eval.csv")["env_steps"]) == {24}
    assert find_run_dirs(run.parent) == [run]  # the moved-aside run is not a run of its own
    capsys.readouterr()
    with pytest.raises(SystemExit):
        train_here(run, "train.overwrite=true")
    assert capsys.readouterr().err.startswith("config error: train.overwrite: only applies with train.resume=false")


def test_case3_a_resume_that_changes_the_model_is_refused_before_anything_is_written(run, capsys):
    before = snapshot(run)
    with pytest.raises(RunFolderError, match=r"config.yaml: resuming would change model.nlayer: 1 -> 2; "
                                             r"train.lr: 0.0001 -> 0.001; the checkpoint was trained with"):
        train_here(run, "model.nlayer=2", "train.lr=0.001", "train.env_steps=48")
    assert snapshot(run) == before
    from unizero_mt.run_setup import load_run

    assert load_run(run, torch.device("cpu")).cfg.model.nlayer == 1  # analysis.tsne still reads the folder
    train_here(run, "eval.interval=20", "train.env_steps=48")
    assert "[resume] config change: eval.interval: 40 -> 20" in capsys.readouterr().out
    assert "interval: 20\n" in (run / "config.yaml").read_text()


def test_case4_a_never_finite_loss_ends_the_run_as_diverged(tmp_path):
    run = tmp_path / "run"
    out = train(run, "train.lr=1e6", "train.max_skipped_updates=10", "train.env_steps=80")
    assert out.returncode == 3, out.stderr[-3000:]
    assert "train.max_skipped_updates: 10 updates in a row had a non-finite loss" in out.stderr
    info = read_json(run / "run.json")
    assert info["status"] == "diverged" and "TrainingDiverged" in info["error"]
    phases = pd.read_csv(run / "metrics" / "train.csv").query("task == 'all'")
    assert len(phases) >= 3 and (phases["skipped_updates"].iloc[1:] > 0).all()  # every phase counts its skips
    attempted = phases["update"] + phases["skipped_updates"].cumsum()
    owed = [math.floor(0.25 * steps) for steps in phases["env_steps"]]
    assert list(attempted[:-1]) == owed[:-1]  # each phase did what was owed: skipped updates are not owed again
    assert phases["skipped_updates"].sum() - (phases["update"].iloc[-1] - 1) >= 10


def test_case4_a_short_run_that_ends_skipping_updates_is_diverged_not_done(tmp_path):
    """Fewer updates than train.max_skipped_updates: the in-a-row rule cannot fire, the end-of-run rule does."""
    run = tmp_path / "run"
    out = train(run, "train.lr=1e6")  # 10 updates owed; the first one makes every later loss non-finite
    assert out.returncode == 3, out.stderr[-3000:]
    assert "diverged: the run ended inside a streak of 9 skipped (non-finite) updates" in out.stderr
    assert "; 1 update applied in 40 env steps/task" in out.stderr
    info = read_json(run / "run.json")
    assert info["status"] == "diverged" and info["updates"] == 1 and info["env_steps"] == {"Pong": 40, "Boxing": 40}


def test_divergence_at_the_end_of_a_run():
    from unizero_mt.train import divergence_at_end

    assert divergence_at_end(100, 0, 0, 0.5) is None and divergence_at_end(0, 0, 0, 0.5) is None
    assert divergence_at_end(70, 30, 0, 0.5) is None and divergence_at_end(50, 50, 0, 0.5) is None  # not most
    assert "streak of 1 skipped" in divergence_at_end(99, 1, 1, 0.5)  # the last update was skipped
    assert "51 of its 100 updates were skipped" in divergence_at_end(49, 51, 0, 0.5)
    assert divergence_at_end(49, 51, 0, 0.6) is None  # train.max_skipped_fraction


def test_case5_a_replay_that_cannot_fit_in_ram_is_refused_with_the_numbers(finished, tmp_path):
    from unizero_mt.data.replay import replay_nbytes
    from unizero_mt.run_setup import available_ram

    full = replay_nbytes(2000, 2, 18)  # the smoke preset's replay per task
    for replay in (finished / "checkpoints" / "step_000000040").glob("replay_*.npz"):
        assert replay.stat().st_size < 0.03 * full  # 40 of 2000 transitions: the filled rows only
    need = 2 * replay_nbytes(2_000_000, 2, 18)
    if (available_ram() or need) >= need:
        pytest.skip("this machine has the RAM")
    run = tmp_path / "run"
    out = train(run, "train.buffer_capacity=2000000")
    assert out.returncode == 2
    assert out.stderr.startswith("config error: train.buffer_capacity: the run needs replay 2000000 transitions/task")
    assert "GiB available" in out.stderr and "train.allow_oversubscribe=true" in out.stderr
    assert not (run / "run.json").exists()


@pytest.mark.parametrize("damage, message", [
    ("truncate state.pt", r"step_000000040/state.pt: truncated or damaged \(\d+ bytes, saved \d+\)"),
    ("truncate rank_0.pt", r"step_000000040/rank_0.pt: truncated or damaged"),
    ("truncate replay_1.npz", r"step_000000040/replay_1.npz: truncated or damaged"),
    ("delete rank_0.pt", r"step_000000040/rank_0.pt: file is missing"),
    ("corrupt state.pt", r"step_000000040/state.pt: damaged or unreadable \("),
])
def test_case6_a_damaged_checkpoint_names_the_file_and_the_previous_step(run, damage, message):
    action, name = damage.split()
    path = run / "checkpoints" / "step_000000040" / name
    if action == "delete":
        path.unlink()
    elif action == "truncate":
        path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    else:
        path.write_bytes(b"\x00" * path.stat().st_size)
    before = snapshot(run)
    with pytest.raises(RunFolderError, match=message + rf".*; remove {run}/checkpoints/step_000000040 to resume "
                                                       "from step_000000032"):
        train_here(run, "train.env_steps=48")
    assert snapshot(run) == before


def test_case6_a_crash_before_the_first_step_marks_the_run_failed(run):
    path = run / "checkpoints" / "step_000000040" / "replay_1.npz"
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF  # same size, and its zip directory still reads: only loading finds it
    path.write_bytes(bytes(data))
    with pytest.raises(RunFolderError, match=r"replay_1.npz: damaged or unreadable \(BadZipFile: Bad CRC-32"):
        train_here(run, "train.env_steps=48")
    info = read_json(run / "run.json")
    assert info["status"] == "failed" and "replay_1.npz" in info["error"]
    assert [r["state"] for r in status.collect_rows(run)] == ["failed"]


@pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has CUDA")
def test_case6_cuda_without_cuda_is_a_config_error_before_anything_is_written(tmp_path):
    with pytest.raises(ConfigError, match=r"train.device: cuda asked for, but torch sees no CUDA device"):
        train_here(tmp_path / "run", "train.device=cuda")
    assert not (tmp_path / "run").exists()


def test_case6_user_errors_on_the_command_line_are_one_line(run, tmp_path):
    (tmp_path / "file").write_text("")
    checks = [([*TINY, f"hydra.run.dir={tmp_path / 'file' / 'run'}"], "config error: hydra.run.dir: "),
              ([*TINY, "train.resume=false", f"hydra.run.dir={run}"], f"error: {run}: holds a run (checkpoints/)"),
              (["-m", *TINY, "model.nlayer=1,x", f"hydra.sweep.dir={tmp_path / 'multi'}"],
               "config error: model.nlayer: Value 'x' of type 'str' could not be converted to Integer")]
    for args, message in checks:
        out = subprocess.run([sys.executable, "-m", "unizero_mt.train", *args], capture_output=True, text=True,
                             env=ENV, timeout=120)
        assert out.returncode == 2 and out.stderr.startswith(message), out.stderr
        assert len(out.stderr.strip().splitlines()) == 1, out.stderr
    assert not (tmp_path / "multi").exists()


def test_case6_analysis_clis_refuse_bad_input_in_one_line(tmp_path, capsys):
    table = tmp_path / "scores.csv"
    table.write_text("game,ours\nPong,3\nBoxing,inf\nAlien,\nHero,5000\n")
    for main, args, message in [
        (scores.main, [str(tmp_path)], f"error: {tmp_path}: is a directory, not a CSV (run and sweep folders go "
                                       "to analysis.curves or analysis.scaling)"),
        (scores.main, [str(table)], f"error: {table}: 2 score cell(s) are blank or not finite: row 3 (Boxing): ours "
                                    "is inf; row 4 (Alien): ours is blank (--drop-non-finite leaves them out)"),
        (tsne.main, [str(tmp_path), "--out", str(tmp_path / "out")],
         f"python -m analysis.tsne: error: {tmp_path}: not a run folder (no config.yaml)"),
    ]:
        with pytest.raises(SystemExit) as exited:
            main(args)
        err = capsys.readouterr().err
        assert exited.value.code == 2 and err.strip() == message, err
    scores.main([str(table), "--drop-non-finite"])
    out = capsys.readouterr()
    assert "left out row 3 (Boxing): ours is inf" in out.err and re.search(r"Boxing\s+NaN", out.out)

