"""Atomic checkpoints: model, learner, RNG, counters and replay, in one directory per save.

A save writes ``checkpoints/.tmp-<steps>/``, renames it to ``checkpoints/step_<steps>/`` and then
atomically rewrites ``checkpoints/latest``; a kill at any point leaves the previous checkpoint whole.
"""
from __future__ import annotations

import os
import shutil
from pathlib import Path

import numpy as np
import torch

from unizero_mt.data.replay import TaskReplay


def checkpoint_dir(run_dir: Path) -> Path:
    return Path(run_dir) / "checkpoints"


def save(run_dir: Path, env_steps: int, state: dict, replays: list[TaskReplay]) -> Path:
    root = checkpoint_dir(run_dir)
    root.mkdir(parents=True, exist_ok=True)
    name = f"step_{env_steps:09d}"
    tmp = root / f".tmp-{name}"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir()
    torch.save(state, tmp / "state.pt")
    for k, replay in enumerate(replays):
        np.savez(tmp / f"replay_{k}.npz", **replay.state_dict())
    final = root / name
    shutil.rmtree(final, ignore_errors=True)
    os.replace(tmp, final)
    pointer = root / "latest.tmp"
    pointer.write_text(name)
    os.replace(pointer, root / "latest")
    for old in root.glob("step_*"):
        if old.name != name:
            shutil.rmtree(old, ignore_errors=True)
    return final


def latest(run_dir: Path) -> Path | None:
    pointer = checkpoint_dir(run_dir) / "latest"
    if not pointer.exists():
        return None
    path = checkpoint_dir(run_dir) / pointer.read_text().strip()
    if not (path / "state.pt").exists():
        raise FileNotFoundError(f"{pointer} names {path.name}, which has no state.pt")
    return path


def load_state(path: Path, device: torch.device) -> dict:
    return torch.load(path / "state.pt", map_location=device, weights_only=False)


def load_replays(path: Path, replays: list[TaskReplay]) -> None:
    for k, replay in enumerate(replays):
        file = path / f"replay_{k}.npz"
        if not file.exists():
            raise FileNotFoundError(f"checkpoint {path} lacks {file.name}: was the task list changed?")
        with np.load(file) as data:
            replay.load_state_dict(dict(data))
