"""The run folder's rules: starting, resuming and saving checkpoints, and run.json's writer.

The folder's layout and readers are ``unizero_mt.run_files``; its lock is ``unizero_mt.run_lock``.

Failure semantics: a problem with a file raises ``RunFolderError``, one line naming the file (the
CLIs exit 2 with it). Refusals leave the folder as it was: the folder is in use, a start would
replace a run, a resume would change what the checkpoint was trained with, a checkpoint file is
damaged. Once a run has started, any failure marks run.json ``failed`` (``diverged`` when the loss
stayed non-finite). Nothing here deletes a run: a save removes older checkpoints only after the new
one is complete, and ``overwrite`` moves the old run aside.
"""
from __future__ import annotations

import os
import re
import shutil
from collections.abc import Iterable
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from unizero_mt.atomic_io import write_json_atomic, write_text_atomic
from unizero_mt.run_files import (
    CHECKPOINTS_DIR,
    CONFIG_FILE,
    EVAL_FILE,
    HEALTH_FILE,
    INDEX_FILE,
    LATEST_FILE,
    LOCK_FILE,
    OVERWRITTEN_DIR,
    RUN_FILE,
    TRAIN_FILE,
    RunFolderError,
    flatten_config,
    now,
    read_config,
    read_json,
    write_failed,
)
from unizero_mt.run_lock import RunLock, lock_holder

RUN_ENTRIES = (RUN_FILE, CONFIG_FILE, "metrics", CHECKPOINTS_DIR, "wandb")  # what overwrite moves aside

_STEP = re.compile(r"step_(\d{9})(?:_r(\d+))?")


def config_changes(saved: dict[str, Any], new: dict[str, Any],
                   resumable: Iterable[str]) -> tuple[list[str], list[str]]:
    """Keys whose value differs between two configs, as ``key: old -> new``: (refused, allowed).

    A key is allowed when it equals or falls under (``eval`` covers ``eval.interval``) an entry of
    ``resumable``; keys only one config has (added or removed since) are not compared.
    """
    old_flat, new_flat = flatten_config(saved), flatten_config(new)
    resumable = tuple(resumable)
    refused, allowed = [], []
    for key in sorted(old_flat.keys() & new_flat.keys()):
        if old_flat[key] != new_flat[key]:
            ok = any(key == r or key.startswith(r + ".") for r in resumable)
            (allowed if ok else refused).append(f"{key}: {old_flat[key]!r} -> {new_flat[key]!r}")
    return refused, allowed


def step_key(path: Path) -> tuple[int, int] | None:
    """(env steps, re-save number) of a checkpoint directory name, None for anything else."""
    m = _STEP.fullmatch(path.name)
    return (int(m.group(1)), int(m.group(2) or 0)) if m else None


@dataclass
class Start:
    """What a training start does with its folder, decided before anything in it is written."""

    resume_from: Path | None  # the checkpoint to continue from
    move_aside: bool  # the folder's run goes to overwritten/<time>/ first
    warnings: list[str]
    changes: list[str]  # allowed config changes, 'key: old -> new'


class RunFolder:
    """One run folder: where each file lives, and the rules for starting, resuming and saving."""

    def __init__(self, root: str | Path):
        self.root = Path(root)
        self.run_file = self.root / RUN_FILE
        self.config_file = self.root / CONFIG_FILE
        self.eval_file = self.root / EVAL_FILE
        self.train_file = self.root / TRAIN_FILE
        self.health_file = self.root / HEALTH_FILE
        self.checkpoints = self.root / CHECKPOINTS_DIR
        self.latest_file = self.checkpoints / LATEST_FILE

    def create(self) -> None:
        """Make the folder, or fail naming it when it cannot be written."""
        try:
            self.root.mkdir(parents=True, exist_ok=True)
            probe = self.root / f".write-test-{os.getpid()}"
            probe.write_text("")
            probe.unlink()
        except OSError as e:
            raise RunFolderError(f"{self.root}: run folder cannot be written ({e.strerror or e})") from None

    def lock(self) -> RunLock:
        return RunLock(self.root)

    # --- status ---------------------------------------------------------------------------------

    def info(self, strict: bool = False) -> dict[str, Any]:
        return read_json(self.run_file, strict)

    def status(self) -> str:
        """run.json's status, except that a 'running' run whose lock nobody holds is 'interrupted'."""
        status = str(self.info().get("status", "?"))
        if status == "running" and (self.root / LOCK_FILE).exists() and lock_holder(self.root) is None:
            return "interrupted"
        return status

    def set_status(self, status: str) -> None:
        """Change the status of an existing run.json (the launcher's view of how a job ended)."""
        info = self.info()
        if info:
            write_json_atomic(self.run_file, {**info, "status": status, "updated": now()})

    # --- checkpoint index -----------------------------------------------------------------------

    def steps(self) -> list[Path]:
        """Checkpoint directories, oldest first."""
        if not self.checkpoints.is_dir():
            return []
        return sorted((p for p in self.checkpoints.iterdir() if p.is_dir() and step_key(p)), key=step_key)

    def holds_run(self) -> bool:
        return bool(self.steps()) or self.latest_file.exists()

    def problem(self, step: Path) -> str | None:
        """What makes a checkpoint unusable ('<file>: ...'), or None when every file is whole."""
        index_path = step / INDEX_FILE
        if not index_path.exists():  # saved before checkpoints had an index
            return None if (step / "state.pt").is_file() else f"{step / 'state.pt'}: file is missing"
        try:
            files = read_json(index_path, strict=True)["files"]
        except (RunFolderError, KeyError) as e:
            return f"{index_path}: unreadable ({e})"
        for name, size in files.items():
            path = step / name
            if not path.is_file():
                return f"{path}: file is missing"
            if path.stat().st_size != size:
                return f"{path}: truncated or damaged ({path.stat().st_size} bytes, saved {size})"
        return None

    def index(self, step: Path) -> dict[str, Any]:
        """The checkpoint's index.json ({} for checkpoints saved before it existed)."""
        return read_json(step / INDEX_FILE, strict=True) if (step / INDEX_FILE).exists() else {}

    def damaged(self, step: Path, detail: str) -> RunFolderError:
        """The error for a damaged checkpoint file: what to do, with the previous checkpoint if one is kept."""
        earlier = [s for s in self.steps() if step_key(s) < step_key(step) and self.problem(s) is None]
        hint = (f"remove {step} to resume from {earlier[-1].name}" if earlier else
                "no earlier checkpoint is kept; train.overwrite=true starts over and moves this run aside")
        return RunFolderError(f"{detail}; {hint}")

    def resume_point(self) -> tuple[Path | None, str | None]:
        """The checkpoint to resume from and a warning when ``latest`` could not be used.

        ``latest`` missing or naming no checkpoint: the newest complete one, with a warning. ``latest``
        naming a damaged one: an error naming the file (resuming from an older step would silently
        lose training).
        """
        steps = self.steps()
        warning = None
        if self.latest_file.exists():
            name = self.latest_file.read_bytes().decode(errors="replace").strip()
            step = self.checkpoints / name
            if step_key(step) and step.is_dir():
                problem = self.problem(step)
                if problem:
                    raise self.damaged(step, problem)
                return step, None
            warning = f"{self.latest_file} names {name[:40]!r}, which is not a checkpoint"
        elif steps:
            warning = f"{self.latest_file} is missing"
        complete = [s for s in steps if self.problem(s) is None]
        if complete:
            return complete[-1], f"{warning}; resuming from the newest complete checkpoint, {complete[-1].name}"
        if steps or warning:
            detail = f" ({self.problem(steps[-1])})" if steps else ""
            raise RunFolderError(f"{self.checkpoints}: no complete checkpoint{detail}; train.overwrite=true starts "
                                 "over and moves this run aside")
        return None, None

    def plan_start(self, config: dict[str, Any], resume: bool, overwrite: bool, resumable: Iterable[str]) -> Start:
        """Where a start with ``config`` continues from; RunFolderError for a start that would replace
        this folder's run or resume it under a config its checkpoint was not trained with."""
        if not self.holds_run():
            return Start(None, False, self.start_over_warning(), [])
        if not resume:
            if overwrite:
                return Start(None, True, [], [])
            raise RunFolderError(f"{self.root}: holds a run ({self.checkpoints.name}/) and train.resume=false would "
                                 "start over in it; set train.overwrite=true to move it into "
                                 f"{OVERWRITTEN_DIR}/ first, or pick another hydra.run.dir")
        step, warning = self.resume_point()
        refused, allowed = config_changes(read_config(self.root), config, resumable)
        if refused:
            raise RunFolderError(f"{self.config_file}: resuming would change {'; '.join(refused)}; the checkpoint was "
                                 "trained with the saved values (keep them, or pick another hydra.run.dir)")
        return Start(step, False, [warning] if warning else [], allowed)

    def start_over_warning(self) -> list[str]:
        """A start in a folder that a run began (run.json, or a save cut off before it was published) but that holds
        no complete checkpoint: one line saying that training starts over; [] in a new folder."""
        partial = sorted(p.name for p in self.checkpoints.glob(".tmp-*")) if self.checkpoints.is_dir() else []
        if not partial and not self.run_file.exists():
            return []
        found = f"only a save cut off before it was complete ({', '.join(partial)})" if partial else "no checkpoint"
        return [f"{self.checkpoints}: {found}, no complete checkpoint to resume from: the run starts over from "
                "0 env steps (its metrics rows are dropped)"]

    def save_dir(self, name: str, create: bool) -> Path:
        """The directory a save is written into before ``publish``; ``create`` empties or makes it."""
        tmp = self.checkpoints / f".tmp-{name}"
        if create:
            shutil.rmtree(tmp, ignore_errors=True)
            tmp.mkdir(parents=True)
        return tmp

    def publish(self, tmp: Path, env_steps: int, world: int, keep: int) -> Path:
        """Index and fsync the files of a finished save, rename it into place, point ``latest`` at it,
        and only then remove checkpoints beyond the newest ``keep``."""
        files = {}
        for path in sorted(tmp.iterdir()):
            with path.open("rb") as f:
                os.fsync(f.fileno())
            files[path.name] = path.stat().st_size
        write_json_atomic(tmp / INDEX_FILE, {"env_steps": env_steps, "world": world, "saved": now(), "files": files})
        name, resave = f"step_{env_steps:09d}", 0
        final = self.checkpoints / name
        while final.exists():  # a second save at one step never replaces the one `latest` names
            resave += 1
            final = self.checkpoints / f"{name}_r{resave}"
        os.replace(tmp, final)
        write_text_atomic(self.latest_file, final.name)
        complete = [s for s in self.steps() if self.problem(s) is None]
        for old in complete[:-keep]:
            if step_key(old) < step_key(final):
                shutil.rmtree(old)
        return final

    def drop_partial_saves(self) -> None:
        """Remove saves a killed process left half-written (only ever called under the lock)."""
        for tmp in self.checkpoints.glob(".tmp-*") if self.checkpoints.is_dir() else []:
            shutil.rmtree(tmp, ignore_errors=True)

    def move_aside(self) -> Path:
        """Move the run's files into ``overwritten/<time>/`` (``train.overwrite``): nothing is deleted."""
        stamp = datetime.now(timezone.utc).strftime("%Y%m%d-%H%M%S")
        dest, n = self.root / OVERWRITTEN_DIR / stamp, 0
        while dest.exists():
            n += 1
            dest = dest.with_name(f"{stamp}-{n}")
        dest.mkdir(parents=True)
        for entry in RUN_ENTRIES:
            if (self.root / entry).exists():
                os.replace(self.root / entry, dest / entry)
        return dest


class RunRecord:
    """run.json: what analysis and the sweep status table read about a run."""

    def __init__(self, folder: RunFolder, identity: dict[str, Any]):
        self.path = folder.run_file
        previous = folder.info()
        self.info = {"name": folder.root.name, **identity, "status": "running", "env_steps": {}, "updates": 0,
                     "wall_time_s": 0.0, "last_normalized_mean": previous.get("last_normalized_mean"),
                     "started": previous.get("started", now()), "updated": now()}

    def update(self, **fields: Any) -> None:
        """Record ``fields``; a failed write is ``write_failed`` (the previous run.json stays whole)."""
        self.info.update(fields, updated=now())
        try:
            write_json_atomic(self.path, self.info)
        except OSError as err:
            raise write_failed(self.path, err) from None
