"""The training state: everything a run carries from one update phase to the next, and its checkpoint.

``TrainState.save`` writes a checkpoint of it (``checkpoint`` reads one back, ``RunFolder.publish`` puts it
in place); ``TrainState.load`` continues from one exactly: weights, learner, counters, RNG streams, replay,
and the actors' envs, observations and inference contexts (``collect.Actor.state_dict``), which the trainer
hands back to the actors it builds (``actor_states``).
"""
from __future__ import annotations

import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch

from unizero_mt.checkpoint import Checkpoint, device_rng_state, read_file, restore_device_rng, weights_digest
from unizero_mt.data.replay import TaskReplay
from unizero_mt.distributed import Dist, barrier
from unizero_mt.learn.learner import Learner
from unizero_mt.metrics import Progress
from unizero_mt.model.unizero.world_model import WorldModel
from unizero_mt.run_files import write_failed
from unizero_mt.run_folder import RunFolder


def save_torch(obj: Any, path: Path) -> None:
    """``torch.save`` into ``path``; a failed write raises its OSError (torch wraps it in a RuntimeError)."""
    with path.open("wb") as f:
        try:
            torch.save(obj, f)
        except RuntimeError as err:
            if isinstance(err.__context__, OSError):
                raise err.__context__ from None
            raise


@dataclass
class TrainState:
    """Everything a run carries from one update phase to the next; ``save``/``load`` checkpoint it."""

    model: WorldModel
    learner: Learner  # optimizer, target model, update counts
    replays: list[TaskReplay]  # this process's tasks
    games: list[str]  # this process's tasks, by name
    rng: np.random.Generator  # minibatch sampling and the reanalyze draw
    search_rng: torch.Generator  # MCTS root noise and action sampling
    ctx: Dist = field(default_factory=Dist)
    env_steps: int = 0  # per task
    wall_before_s: float = 0.0  # training time of this run's earlier processes
    started: float = field(default_factory=time.time)
    saves: int = 0
    batches: Any = None  # the update phase's Prefetcher while one runs: its rng_state is the one to save
    # The actors whose state a checkpoint keeps, by role ("collect", and "eval" once built): collect.Actor
    actors: dict[str, Any] = field(default_factory=dict)
    actor_states: dict[str, dict] = field(default_factory=dict)  # read from the checkpoint, for the actors to load

    def wall_time_s(self) -> float:
        return self.wall_before_s + time.time() - self.started

    def state_dict(self) -> dict[str, Any]:
        """Rank 0's part: weights, learner and counters (the same on every rank)."""
        return {"model": self.model.state_dict(), "learner": self.learner.state_dict(), "env_steps": self.env_steps,
                "wall_time_s": self.wall_time_s()}

    def rank_state_dict(self) -> dict[str, Any]:
        """This rank's part: its RNG streams (the device's default one too: dropout on a GPU draws from it)
        and what it collected."""
        rng = self.rng.bit_generator.state if self.batches is None else self.batches.rng_state
        return {"numpy_rng": rng, "search_rng": self.search_rng.get_state(),
                "torch_rng": torch.get_rng_state(), **device_rng_state(self.search_rng.device),
                "tasks": self.games, "weights_sha1": weights_digest(self.model),
                "collected": {g: int(r.written.sum()) for g, r in zip(self.games, self.replays)},
                "actors": {role: actor.state_dict() for role, actor in self.actors.items()}}

    def load(self, folder: RunFolder, ckpt: Checkpoint) -> None:
        """Continue from ``ckpt``: weights, learner, counters, RNG streams and replay."""
        self.model.load_state_dict(ckpt.state["model"])
        self.learner.load_state_dict(ckpt.state["learner"])
        self.env_steps, self.wall_before_s = int(ckpt.state["env_steps"]), float(ckpt.state["wall_time_s"])
        if ckpt.rank_state is not None:
            self.rng.bit_generator.state = ckpt.rank_state["numpy_rng"]
            self.search_rng.set_state(ckpt.rank_state["search_rng"])
            torch.set_rng_state(ckpt.rank_state["torch_rng"])
            restore_device_rng(ckpt.rank_state, self.search_rng.device)
            self.actor_states = dict(ckpt.rank_state.get("actors", {}))
        for replay in self.replays:
            def load_replay(path: Path, replay: TaskReplay = replay) -> None:
                with np.load(path) as data:  # read array by array: one array's copy at a time
                    replay.load_state_dict(data)

            read_file(folder, ckpt.step, f"replay_{replay.task_id}.npz", load_replay)
            if "collect" not in self.actor_states:  # the envs start new episodes: the replay's streams break here
                replay.start_episodes()

    def save(self, folder: RunFolder, keep: int, progress_s: float, log: Callable[[str], None]) -> Path:
        """Write a checkpoint of this state and publish it; safe to call from a preemption signal handler."""
        self.saves += 1  # a save from a signal handler during a save gets its own directory
        name = f"step_{self.env_steps:09d}"
        tmp = folder.save_dir(f"{name}-{self.saves}", create=self.ctx.is_main)
        barrier(self.ctx)
        files = [("state.pt", self.state_dict)] if self.ctx.is_main else []
        files.append((f"rank_{self.ctx.rank}.pt", self.rank_state_dict))
        progress = Progress("checkpoint", len(files) + len(self.replays), f"files of {name}", progress_s, log)
        path = tmp
        try:
            for written, (file, make) in enumerate(files, 1):
                path = tmp / file
                save_torch(make(), path)
                progress.step(written)
            for written, replay in enumerate(self.replays, len(files) + 1):
                path = tmp / f"replay_{replay.task_id}.npz"
                np.savez(path, **replay.state_dict())
                progress.step(written)
            barrier(self.ctx)
            if self.ctx.is_main:
                path = folder.checkpoints
                final = folder.publish(tmp, self.env_steps, self.ctx.world, keep)
                progress.finish(f"{final.name}: {sum(f.stat().st_size for f in final.iterdir()) / 2**20:.1f} MiB")
        except BaseException as err:  # a full disk, Ctrl-C: the partial save goes, `latest` names the previous one
            shutil.rmtree(tmp, ignore_errors=True)
            if isinstance(err, OSError):
                raise write_failed(Path(err.filename) if err.filename else path, err) from None
            raise
        barrier(self.ctx)
        return folder.checkpoints / folder.latest_file.read_text().strip()
