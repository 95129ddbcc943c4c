"""Run-folder records: tidy CSV metrics, the run.json summary, and optional wandb."""
from __future__ import annotations

import csv
import json
import os
from pathlib import Path
from typing import Any

EVAL_COLUMNS = ["env_steps", "task", "return_mean", "return_std", "episodes", "normalized_score", "updates",
                "wall_time_s"]
TRAIN_COLUMNS = ["update", "env_steps", "task", "loss_total", "loss_latent", "loss_reward", "loss_policy",
                 "loss_value", "policy_entropy", "grad_norm", "skipped_updates"]


def write_text_atomic(path: Path, text: str) -> None:
    """Write via a temporary file and a rename, so a reader never sees a partial file."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def write_json_atomic(path: Path, obj: Any) -> None:
    write_text_atomic(path, json.dumps(obj, indent=2, default=str))


def read_rows(path: Path, env_steps: int) -> list[dict[str, str]]:
    """The rows of a metrics CSV logged at ``env_steps`` (none if the file does not exist)."""
    if not path.exists():
        return []
    with path.open(newline="") as f:
        return [r for r in csv.DictReader(f) if int(float(r["env_steps"])) == env_steps]


class CsvLog:
    """Append-only CSV with a fixed header; each append is flushed so a kill loses nothing written."""

    def __init__(self, path: Path, columns: list[str]):
        self.path = path
        self.columns = columns
        path.parent.mkdir(parents=True, exist_ok=True)
        if not path.exists():
            with path.open("w", newline="") as f:
                csv.writer(f).writerow(columns)

    def append(self, rows: list[dict[str, Any]]) -> None:
        with self.path.open("a", newline="") as f:
            writer = csv.DictWriter(f, self.columns, extrasaction="ignore")
            writer.writerows(rows)
            f.flush()
            os.fsync(f.fileno())

    def truncate_after(self, env_steps: int) -> None:
        """Drop rows logged after the checkpoint a resumed run continues from (rewritten atomically)."""
        with self.path.open(newline="") as f:
            rows = [r for r in csv.DictReader(f) if int(float(r["env_steps"])) <= env_steps]
        tmp = self.path.with_suffix(".tmp")
        with tmp.open("w", newline="") as f:
            writer = csv.DictWriter(f, self.columns, extrasaction="ignore")
            writer.writeheader()
            writer.writerows(rows)
        os.replace(tmp, self.path)


class Wandb:
    """wandb when ``mode`` is offline/online; a no-op when disabled (the default)."""

    def __init__(self, mode: str, project: str, run_dir: Path, config: dict, name: str):
        self.run = None
        if mode != "disabled":
            import wandb

            self.run = wandb.init(project=project, dir=str(run_dir), config=config, name=name, mode=mode,
                                  resume="allow", id=name.replace("/", "-"))

    def log(self, values: dict[str, float], step: int) -> None:
        if self.run is not None:
            self.run.log(values, step=step)

    def finish(self) -> None:
        if self.run is not None:
            self.run.finish()
