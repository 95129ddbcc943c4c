"""The run folder's checkpoint index and lock, and replay checkpoints that hold only the filled rows."""
import io
import json
import os
import signal
import socket
import subprocess
import sys
import time

import numpy as np
import pytest

from unizero_mt.data.replay import TaskReplay, replay_nbytes
from unizero_mt.run_files import RunFolderError
from unizero_mt.run_folder import RunFolder, config_changes
from unizero_mt.run_lock import RunInUse, RunLock, lock_holder


def save(folder: RunFolder, env_steps: int, keep: int = 2, payload: bytes = b"weights"):
    tmp = folder.save_dir(f"step_{env_steps:09d}-0", create=True)
    (tmp / "state.pt").write_bytes(payload)
    (tmp / "rank_0.pt").write_bytes(b"rng")
    return folder.publish(tmp, env_steps, world=1, keep=keep)


def test_saves_publish_whole_then_prune_and_a_resave_gets_a_new_name(tmp_path, monkeypatch):
    folder = RunFolder(tmp_path)
    first = save(folder, 16)
    assert folder.resume_point() == (first, None) and first.name == "step_000000016"
    published = []
    real_replace = os.replace

    def replace_and_check(src, dst):  # whenever something is renamed into place, `latest` names a whole save
        if folder.latest_file.exists():
            published.append(folder.problem(folder.checkpoints / folder.latest_file.read_text()) is None)
        return real_replace(src, dst)

    monkeypatch.setattr(os, "replace", replace_and_check)
    second = save(folder, 16)
    third = save(folder, 32)
    monkeypatch.undo()
    assert published and all(published)
    assert second.name == "step_000000016_r1" and folder.resume_point() == (third, None)
    assert not first.exists() and second.exists()  # keep=2: the older save is removed only after the new one


def test_missing_or_garbled_latest_falls_back_to_the_newest_complete_save(tmp_path):
    folder = RunFolder(tmp_path)
    save(folder, 16)
    good = save(folder, 32)
    broken = folder.checkpoints / "step_000000048"  # a save whose file went missing afterwards
    broken.mkdir()
    (broken / "index.json").write_text(json.dumps({"files": {"state.pt": 7}}))
    for latest in (None, b"\x00garbage\n", b"step_000000099"):
        if latest is None:
            folder.latest_file.unlink()
        else:
            folder.latest_file.write_bytes(latest)
        step, warning = folder.resume_point()
        assert step == good and "resuming from the newest complete checkpoint, step_000000032" in warning
    folder.latest_file.write_text("step_000000048")  # naming a damaged save: an error, not a silent step back
    with pytest.raises(RunFolderError, match=r"step_000000048/state.pt: file is missing; remove .*step_000000048 "
                                             r"to resume from step_000000032"):
        folder.resume_point()


def test_a_truncated_file_is_named_with_its_size(tmp_path):
    folder = RunFolder(tmp_path)
    only = save(folder, 16, payload=b"x" * 100)
    (only / "state.pt").write_bytes(b"x" * 10)
    with pytest.raises(RunFolderError, match=r"state.pt: truncated or damaged \(10 bytes, saved 100\); no earlier "
                                             r"checkpoint is kept; train.overwrite=true"):
        folder.resume_point()


def _npz_bytes(replay: TaskReplay) -> int:
    buffer = io.BytesIO()
    np.savez(buffer, **replay.state_dict())
    return buffer.getbuffer().nbytes


def _fill(replay: TaskReplay, steps: int, rng: np.random.Generator) -> None:
    n, a = replay.num_slots, replay.num_actions
    for _ in range(steps):
        replay.add_step(rng.integers(0, 255, (n, 3, 64, 64), dtype=np.uint8), rng.integers(0, a, n),
                        rng.random(n, dtype=np.float32), np.zeros(n, np.float32), np.zeros(n, bool),
                        np.full((n, a), 1 / a, np.float32), np.zeros(n, np.float32), rng.random(n) < 0.02,
                        rng.integers(0, 255, (n, 3, 64, 64), dtype=np.uint8))


def test_a_replay_checkpoint_holds_only_the_filled_rows(tmp_path):
    rng = np.random.default_rng(0)
    tenth, full = TaskReplay(2000, 2, 18, 0), TaskReplay(2000, 2, 18, 0)
    _fill(tenth, 98, rng)  # ~100 of 1000 rows per slot, with final-frame rows
    _fill(full, 1100, rng)  # wrapped around
    ratio = _npz_bytes(tenth) / _npz_bytes(full)
    assert 0.09 < ratio < 0.11, ratio
    assert _npz_bytes(full) == pytest.approx(replay_nbytes(2000, 2, 18), rel=0.01) == full.nbytes
    for source in (tenth, full):
        restored = TaskReplay(2000, 2, 18, 0)
        np.savez(tmp_path / "r.npz", **source.state_dict())
        with np.load(tmp_path / "r.npz") as data:
            restored.load_state_dict(data)
        a, b = (r.sample(8, 15, np.random.default_rng(1)) for r in (source, restored))
        np.testing.assert_array_equal(a.frames, b.frames)
        np.testing.assert_array_equal(a.policy, b.policy)
    whole_ring = {k: v for k, v in full._arrays().items()}  # checkpoints saved before the filled-rows format
    restored = TaskReplay(2000, 2, 18, 0)
    restored.load_state_dict(whole_ring)
    np.testing.assert_array_equal(restored.frames, full.frames)
    with pytest.raises(ValueError, match="train.buffer_capacity"):
        TaskReplay(4000, 2, 18, 0).load_state_dict(full.state_dict())


def test_config_changes_split_resumable_keys_from_the_rest():
    saved = {"model": {"nlayer": 1}, "train": {"env_steps": 40, "lr": 1e-4}, "eval": {"interval": 40}}
    new = {"model": {"nlayer": 2}, "train": {"env_steps": 80, "lr": 1e-4, "added": 1}, "eval": {"interval": 20}}
    refused, allowed = config_changes(saved, new, ("train.env_steps", "eval"))
    assert refused == ["model.nlayer: 1 -> 2"]
    assert allowed == ["eval.interval: 40 -> 20", "train.env_steps: 40 -> 80"]


HOLD = """
import sys, time
from unizero_mt.run_lock import RunLock
RunLock(sys.argv[1]).acquire()
print("locked", flush=True)
time.sleep(60)
"""


def test_the_lock_refuses_a_second_process_and_a_dead_holder_is_taken_over(tmp_path):
    holder = subprocess.Popen([sys.executable, "-c", HOLD, str(tmp_path)], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "locked"
        assert lock_holder(tmp_path)["pid"] == holder.pid
        with pytest.raises(RunInUse, match=rf"in use by pid {holder.pid} on host {socket.gethostname()} \(since "):
            RunLock(tmp_path).acquire(wait_s=0.3)
    finally:
        holder.send_signal(signal.SIGKILL)
        holder.wait()
    deadline = time.time() + 10
    while lock_holder(tmp_path) is not None and time.time() < deadline:
        time.sleep(0.05)
    lock = RunLock(tmp_path).acquire(wait_s=0.3)
    try:
        assert lock.takeover["pid"] == holder.pid  # the dead holder's details, for the warning
        assert RunLock(tmp_path).acquire() is lock  # nested in the holding process
        lock.release()
        assert lock_holder(tmp_path)["pid"] == os.getpid()
    finally:
        lock.release()
    assert lock_holder(tmp_path) is None and (tmp_path / "run.lock").read_text() == ""
