"""The sweep folder's manifest.json: what was asked for, and one entry per job.

Only the sweep command writes it (the jobs write their own run folders), so there is one writer.
A job entry: name, nlayer, seed, run_dir, overrides, backend, job_id, submitted, state, log, and what
the run is: mode (multitask | single-task), game (single-task), grid values, group (the name less seed
and game).
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from unizero_mt.atomic_io import write_json_atomic
from unizero_mt.run_files import now, read_json

MANIFEST_FILE = "manifest.json"  # in a sweep folder
RUNS_DIR = "runs"


class LaunchError(ValueError):
    """A user error found before anything is submitted; the message names the option."""


@dataclass
class JobEntry:
    """One job of a sweep and what the launcher last knew about it."""

    name: str
    nlayer: int
    seed: int
    run_dir: str
    overrides: list[str]
    backend: str = ""
    job_id: str | None = None
    submitted: str | None = None
    state: str = "new"
    log: str | None = None
    history: list[dict[str, Any]] = field(default_factory=list)
    mode: str = "multitask"
    game: str | None = None
    grid: dict[str, str] = field(default_factory=dict)
    group: str = ""

    def mark(self, state: str, **fields: Any) -> None:
        """Change the state, keeping earlier submissions in ``history``."""
        if "job_id" in fields and self.job_id and fields["job_id"] != self.job_id:
            self.history.append({"job_id": self.job_id, "submitted": self.submitted, "state": self.state})
        for key, value in fields.items():
            setattr(self, key, value)
        self.state = state


class Manifest:
    """Load, merge and save ``DIR/manifest.json``."""

    def __init__(self, sweep_dir: Path):
        self.path = Path(sweep_dir) / MANIFEST_FILE
        data = read_json(self.path)
        self.created: str = data.get("created", now())
        self.args: dict[str, Any] = data.get("args", {})
        self.command: list[str] = data.get("command", [])
        self.jobs: dict[str, JobEntry] = {j["name"]: JobEntry(**j) for j in data.get("jobs", [])}

    def add(self, entry: JobEntry) -> JobEntry:
        """Register a job; an existing job of the same name keeps its history but must have the same overrides."""
        old = self.jobs.get(entry.name)
        if old is None:
            self.jobs[entry.name] = entry
            return entry
        if old.overrides != entry.overrides:
            raise LaunchError(
                f"--sweep-dir {self.path.parent} already holds job {entry.name} with overrides {old.overrides}, "
                f"not {entry.overrides}: its run folder would resume under a different config. "
                f"Use a new --sweep-dir for a different sweep.")
        return old

    def save(self) -> None:
        data = {"created": self.created, "updated": now(), "command": self.command, "args": self.args,
                "jobs": [asdict(j) for j in sorted(self.jobs.values(), key=lambda j: (j.nlayer, j.seed, j.name))]}
        write_json_atomic(self.path, data)
