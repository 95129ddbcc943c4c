"""A run folder's layout, its error type, and the readers of its files and metrics CSVs.

Training, launch and analysis find a run's files through these names:

    config.yaml               resolved config of the run (compared with the new one before a resume)
    run.json                  identity, status and progress (``run_folder.RunRecord`` is its one writer)
    metrics/eval.csv          EVAL_COLUMNS: one row per task per evaluation
    metrics/train.csv         TRAIN_COLUMNS: one row per task and one 'all' row per update phase
    metrics/health.csv        HEALTH_COLUMNS: the learning-health signals, one row per signal and task (``health``)
    checkpoints/step_<n>/     one save; index.json lists its files and their sizes
    checkpoints/latest        the name of the newest save
    run.lock                  flock held by the training process, with its pid, host and start time (``run_lock``)
    launch.json               the launcher's job events (``launch.job``)
    overwritten/<time>/       an earlier run moved aside by ``train.overwrite=true``

A problem with a file raises ``RunFolderError``, one line naming the file (the CLIs exit 2 with it).
"""
from __future__ import annotations

import contextlib
import csv
import io
import json
import os
import shutil
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import yaml

from unizero_mt.atomic_io import write_text_atomic

RUN_FILE = "run.json"
CONFIG_FILE = "config.yaml"
EVAL_FILE = "metrics/eval.csv"
TRAIN_FILE = "metrics/train.csv"
HEALTH_FILE = "metrics/health.csv"
CHECKPOINTS_DIR = "checkpoints"
LATEST_FILE = "latest"
INDEX_FILE = "index.json"
LOCK_FILE = "run.lock"
OVERWRITTEN_DIR = "overwritten"

EVAL_COLUMNS = ["env_steps", "task", "return_mean", "return_std", "episodes", "normalized_score", "updates",
                "wall_time_s"]
HEALTH_COLUMNS = ["update", "env_steps", "task", "signal", "value"]
TRAIN_COLUMNS = ["update", "env_steps", "task", "loss_total", "loss_latent", "loss_reward", "loss_policy",
                 "loss_value", "policy_entropy", "grad_norm", "skipped_updates"]


class RunFolderError(ValueError):
    """A run folder (or a file in it) that cannot be used as asked; the message names it."""


def free_space(path: Path) -> str:
    """The free space on ``path``'s file system (its nearest existing parent's), e.g. '12.3 MiB'."""
    probe = Path(path)
    while not probe.exists() and probe != probe.parent:
        probe = probe.parent
    try:
        free = shutil.disk_usage(probe).free
    except OSError:
        return "unknown"
    return f"{free / 2**30:.2f} GiB" if free >= 2**30 else f"{free / 2**20:.1f} MiB"


class RunWriteError(RunFolderError):
    """A write into a run folder failed (a full disk, a quota, a lost mount) after the run started."""


def write_failed(path: Path, err: OSError) -> RunWriteError:
    """The one-line error of a failed write of ``path``: what the OS said and the free space left there."""
    return RunWriteError(f"{path}: could not be written ({err.strerror or err}); {free_space(path)} free there")


def now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="seconds")


def read_json(path: Path, strict: bool = False) -> dict[str, Any]:
    """A JSON object; a missing or unreadable file reads as {} (status tables must never crash on
    one half-written file), or with ``strict`` raises RunFolderError naming it."""
    try:
        data = json.loads(Path(path).read_text())
        problem = None if isinstance(data, dict) else f"expected a JSON object, got {type(data).__name__}"
    except FileNotFoundError:
        problem = "file is missing"
    except (json.JSONDecodeError, UnicodeDecodeError, IsADirectoryError) as e:
        problem = f"not valid JSON ({e})"
    if problem is None:
        return data
    if strict:
        raise RunFolderError(f"{path}: {problem}")
    return {}


def read_config(run_dir: Path) -> dict[str, Any]:
    """The run's config.yaml as a nested dict ({} when the folder has none)."""
    path = Path(run_dir) / CONFIG_FILE
    if not path.is_file():
        return {}
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as e:
        raise RunFolderError(f"{path}: not valid YAML ({' '.join(str(e).split())})") from None
    return data if isinstance(data, dict) else {}


def dotted(config: dict[str, Any], key: str) -> Any:
    """The value at a dotted key such as ``train.env_steps``, or None where the config lacks it."""
    node: Any = config
    for part in key.split("."):
        if not isinstance(node, dict) or part not in node:
            return None
        node = node[part]
    return node


def flatten_config(config: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested config -> {"group.key": value}."""
    out: dict[str, Any] = {}
    for key, value in config.items():
        if isinstance(value, dict):
            out.update(flatten_config(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


def find_run_dirs(root: str | Path) -> list[Path]:
    """Every run folder (a folder with a run.json) at or below ``root``, sorted; a run's own
    subfolders (e.g. ``overwritten/``) are not runs of their own."""
    root = Path(root)
    if not root.is_dir():
        raise RunFolderError(f"{root}: not a directory")
    if (root / RUN_FILE).is_file():
        return [root]
    found = sorted(p.parent for p in root.rglob(RUN_FILE))
    runs = set(found)
    return [d for d in found if not any(a in runs for a in d.parents)]


def read_rows(path: Path, env_steps: int | None = None) -> list[dict[str, str]]:
    """The rows of a metrics CSV logged at ``env_steps`` (all rows when None; none without the file)."""
    if not Path(path).exists():
        return []
    with Path(path).open(newline="") as f:
        return [r for r in csv.DictReader(f) if env_steps is None or int(float(r["env_steps"])) == env_steps]


class CsvLog:
    """Append-only CSV with a fixed header; each append is flushed so a kill loses nothing written."""

    def __init__(self, path: Path, columns: list[str]):
        self.path = path
        self.columns = columns
        path.parent.mkdir(parents=True, exist_ok=True)
        if not path.exists() or path.stat().st_size == 0:
            write_text_atomic(path, ",".join(columns) + "\n")
        with path.open(newline="") as f:
            header = next(csv.reader(f), [])
        if header != columns:
            raise RunFolderError(f"{path}: header {header} is not {columns}")

    def append(self, rows: list[dict[str, Any]]) -> None:
        """Append ``rows``; a failed write is cut back off (no half row stays) and raised as ``write_failed``."""
        size = self.path.stat().st_size
        try:
            with self.path.open("a", newline="") as f:
                csv.DictWriter(f, self.columns, extrasaction="ignore").writerows(rows)
                f.flush()
                os.fsync(f.fileno())
        except OSError as err:
            with contextlib.suppress(OSError):
                os.truncate(self.path, size)
            raise write_failed(self.path, err) from None

    def truncate_after(self, env_steps: int) -> None:
        """Drop rows logged after the point a run continues from (rewritten atomically)."""
        text = io.StringIO()
        writer = csv.DictWriter(text, self.columns, extrasaction="ignore")
        writer.writeheader()
        writer.writerows(r for r in read_rows(self.path) if int(float(r["env_steps"])) <= env_steps)
        write_text_atomic(self.path, text.getvalue())

