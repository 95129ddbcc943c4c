"""Atomic checkpoints: model, learner, RNG, counters and replay, in one directory per save.

A save writes ``checkpoints/.tmp-<steps>/``, renames it to ``checkpoints/step_<steps>/`` and then
atomically rewrites ``checkpoints/latest``; a kill at any point leaves the previous checkpoint whole.
A second save at the same step (a preemption right after a periodic save) gets a new name
(``step_<steps>_r1``, ...), so the directory ``latest`` names is never replaced in place.
"""
from __future__ import annotations

import os
import shutil
from pathlib import Path

import numpy as np
import torch

from unizero_mt.data.replay import TaskReplay
from unizero_mt.distributed import Dist, barrier
from unizero_mt.metrics import write_text_atomic


def checkpoint_dir(run_dir: Path) -> Path:
    return Path(run_dir) / "checkpoints"


def save(run_dir: Path, env_steps: int, state: dict | None, replays: list[TaskReplay], rank_state: dict,
         ctx: Dist = Dist()) -> Path:
    """Rank 0 writes ``state`` (weights, learner, counters); every rank writes its own replays and
    ``rank_state`` (RNG streams) into the same directory, which rank 0 then publishes."""
    root = checkpoint_dir(run_dir)
    name = f"step_{env_steps:09d}"
    tmp = root / f".tmp-{name}"
    if ctx.is_main:
        root.mkdir(parents=True, exist_ok=True)
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.mkdir()
    barrier(ctx)
    if ctx.is_main:
        torch.save(state, tmp / "state.pt")
    torch.save(rank_state, tmp / f"rank_{ctx.rank}.pt")
    for replay in replays:
        np.savez(tmp / f"replay_{replay.task_id}.npz", **replay.state_dict())
    barrier(ctx)
    final = root / name
    if ctx.is_main:
        resave = 0
        while final.exists():
            resave += 1
            final = root / f"{name}_r{resave}"
        name = final.name
        os.replace(tmp, final)
        write_text_atomic(root / "latest", name)
        for old in root.glob("step_*"):
            if old.name != name:
                shutil.rmtree(old, ignore_errors=True)
    barrier(ctx)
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


def load_rank_state(path: Path, rank: int) -> dict | None:
    """This rank's RNG streams, or None when the checkpoint came from a different world size."""
    file = path / f"rank_{rank}.pt"
    return torch.load(file, weights_only=False) if file.exists() else None


def load_replays(path: Path, replays: list[TaskReplay]) -> None:
    for replay in replays:
        file = path / f"replay_{replay.task_id}.npz"
        if not file.exists():
            raise FileNotFoundError(f"checkpoint {path} lacks {file.name}: was the task list changed?")
        with np.load(file) as data:
            replay.load_state_dict(dict(data))
