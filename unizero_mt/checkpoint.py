"""Reading a checkpoint: its files, checked whole before any of it touches the training state.

A save (``train_state.TrainState.save``) writes ``state.pt`` (rank 0: weights, learner, counters),
``rank_<r>.pt`` (each rank's RNG streams) and ``replay_<task>.npz`` (each rank's tasks, filled rows only)
into a fresh directory, which ``RunFolder.publish`` indexes, renames into place and points ``latest`` at;
older checkpoints are removed only after that. A kill at any point leaves the previous checkpoint whole.
"""
from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch

from unizero_mt.distributed import Dist
from unizero_mt.run_folder import RunFolder


def weights_digest(model: torch.nn.Module) -> str:
    """SHA-1 of all parameters' bytes: equal digests mean bit-identical weights (checked across ranks)."""
    digest = hashlib.sha1()
    for p in model.parameters():
        digest.update(p.detach().float().cpu().numpy().tobytes())
    return digest.hexdigest()


def _first_line(err: BaseException) -> str:
    return (str(err).strip().splitlines() or [""])[0][:200]


def read_file(folder: RunFolder, step: Path, name: str, reader: Callable[[Path], Any]) -> Any:
    """``reader(step / name)``; a missing or unreadable file is a RunFolderError naming it."""
    path = step / name
    if not path.is_file():
        raise folder.damaged(step, f"{path}: file is missing")
    try:
        return reader(path)
    except Exception as err:  # torch, pickle and zip each raise their own kind for a damaged file
        detail = f"{type(err).__name__}: {_first_line(err)}"
        raise folder.damaged(step, f"{path}: damaged or unreadable ({detail})") from None


def read_state(folder: RunFolder, step: Path, device: torch.device) -> dict[str, Any]:
    """A checkpoint's ``state.pt``: weights, learner and counters."""
    return read_file(folder, step, "state.pt", lambda p: torch.load(p, map_location=device, weights_only=False))


def device_rng_state(device: torch.device) -> dict[str, torch.Tensor]:
    """``{"cuda_rng": state}`` of ``device``'s default generator on a GPU; nothing on a CPU (``torch_rng`` is it)."""
    return {"cuda_rng": torch.cuda.get_rng_state(device)} if device.type == "cuda" else {}


def restore_device_rng(rank_state: dict[str, Any], device: torch.device) -> None:
    """Continue ``device``'s default generator from a checkpoint saved on a GPU (a CPU resume has none to set)."""
    if device.type == "cuda" and "cuda_rng" in rank_state:
        torch.cuda.set_rng_state(rank_state["cuda_rng"].cpu(), device)


@dataclass
class Checkpoint:
    """One checkpoint's files as read for this rank, before any of it touches the training state."""

    step: Path
    state: dict[str, Any]  # state.pt
    rank_state: dict[str, Any] | None  # rank_<r>.pt; None when the checkpoint came from another world size
    warning: str | None = None


def read_checkpoint(folder: RunFolder, step: Path, ctx: Dist, device: torch.device,
                    task_ids: list[int]) -> Checkpoint:
    """Read ``state.pt`` and this rank's RNG file and check every replay file opens, naming any damaged file.

    A missing rank file is an error (the run would continue without its RNG streams), unless the
    checkpoint was saved by a different number of processes: then the streams restart from the seed,
    with a warning.
    """
    state = read_state(folder, step, device)
    for k in task_ids:
        read_file(folder, step, f"replay_{k}.npz", lambda p: np.load(p).close())
    saved_world = folder.index(step).get("world", ctx.world)
    if saved_world != ctx.world:
        return Checkpoint(step, state, None, f"{step.name} was saved by {saved_world} process(es), this run has "
                          f"{ctx.world}: RNG streams restart from the seed, so the run is not bit-for-bit the one an "
                          "uninterrupted run would give")
    rank_state = read_file(folder, step, f"rank_{ctx.rank}.pt", lambda p: torch.load(p, weights_only=False))
    return Checkpoint(step, state, rank_state)
