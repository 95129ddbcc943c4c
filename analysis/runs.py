"""Load run folders (one, many, or a sweep) into tidy pandas DataFrames.

Everything is read from the run folders alone, through `unizero_mt.run_files` (which owns their
layout): `run.json` for the run's identity, `config.yaml` as a fallback for fields run.json lacks,
`metrics/eval.csv` for scores.
"""
from __future__ import annotations

import argparse
import os
import warnings
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from launch.manifest import MANIFEST_FILE
from unizero_mt.atomic_io import write_csv_atomic
from unizero_mt.run_files import (
    CONFIG_FILE,
    EVAL_COLUMNS,
    EVAL_FILE,
    RUN_FILE,
    TRAIN_COLUMNS,
    TRAIN_FILE,
    dotted,
    find_run_dirs,
    read_config,
    read_json,
)
from unizero_mt.run_files import RunFolderError as RunLoadError
from unizero_mt.tasks.registry import GAMES, human_normalized_score, max_normalized_score

__all__ = ["CONFIG_FILE", "EVAL_COLUMNS", "EVAL_FILE", "MANIFEST_FILE", "RUN_COLUMNS", "RUN_FILE", "TRAIN_COLUMNS",
           "TRAIN_FILE", "RunLoadError", "Runs", "dotted", "find_run_dirs", "load_eval", "load_run_info",
           "load_runs", "load_runs_or_exit", "load_train", "read_config"]
RUN_COLUMNS = ["run", "model_kind", "nlayer", "params", "seed", "suite"]

# run.json field -> dotted config.yaml key used when run.json lacks it
_CONFIG_FALLBACK = {"nlayer": "model.nlayer", "seed": "train.seed", "model_kind": "model.kind",
                    "suite": "tasks.name", "games": "tasks.games"}


@dataclass
class Runs:
    """Loaded runs: `runs` has one row per run, `eval` one row per run, task and eval point."""

    runs: pd.DataFrame
    eval: pd.DataFrame
    manifests: dict[str, dict[str, Any]]


def load_run_info(run_dir: str | Path) -> dict[str, Any]:
    """One run's identity and progress from run.json, completed from config.yaml."""
    run_dir = Path(run_dir)
    path = run_dir / RUN_FILE
    info = read_json(path, strict=True)
    config = read_config(run_dir)
    for field, key in _CONFIG_FALLBACK.items():
        if info.get(field) is None:
            info[field] = dotted(config, key)
    missing = [f for f in ("nlayer", "params", "seed") if info.get(f) is None]
    if missing:
        raise RunLoadError(f"{path}: missing {', '.join(missing)} (not in {CONFIG_FILE} either)")
    env_steps = info.get("env_steps") or {}
    if not isinstance(env_steps, dict):
        raise RunLoadError(f"{path}: env_steps must map game to steps, got {env_steps!r}")
    try:
        numbers = {f: int(info[f]) for f in ("nlayer", "params", "seed")}
        env_steps_total = int(sum(env_steps.values()))
    except (TypeError, ValueError) as e:
        raise RunLoadError(f"{path}: nlayer, params, seed and env_steps must be integers "
                           f"({e})") from None
    return {
        "run": str(info.get("name") or run_dir.name),
        "model_kind": str(info.get("model_kind") or "unizero"),  # runs from before model.kind were UniZero
        **numbers,
        "suite": str(info.get("suite") or ""),
        "games": list(info.get("games") or []),
        "status": str(info.get("status") or "unknown"),
        "env_steps_total": env_steps_total,
        "updates": info.get("updates"),
        "wall_time_s": info.get("wall_time_s"),
        "last_normalized_mean": info.get("last_normalized_mean"),
        "code_version": info.get("code_version"),
        "started": info.get("started"),
        "updated": info.get("updated"),
        "path": str(run_dir),
    }


def _read_csv(path: Path, columns: list[str]) -> pd.DataFrame:
    try:
        df = pd.read_csv(path)
    except FileNotFoundError:
        raise RunLoadError(f"{path}: file is missing") from None
    except pd.errors.EmptyDataError:
        return pd.DataFrame(columns=columns)
    except pd.errors.ParserError as e:
        raise RunLoadError(f"{path}: not a readable CSV ({e})") from None
    missing = [c for c in columns if c not in df.columns]
    if missing:
        raise RunLoadError(f"{path}: missing column(s) {', '.join(missing)}")
    return df


def _normalize(task: pd.Series, returns: pd.Series, given: pd.Series) -> pd.Series:
    """The file's normalized score, filled from the game registry where the file has none."""
    computed = [human_normalized_score(t, r) if t in GAMES else np.nan
                for t, r in zip(task, returns)]
    return given.astype(float).fillna(pd.Series(computed, index=given.index, dtype=float))


def load_eval(run_dir: str | Path, info: dict[str, Any] | None = None) -> pd.DataFrame:
    """One run's eval rows, tagged with the run's identity columns."""
    run_dir = Path(run_dir)
    info = info or load_run_info(run_dir)
    path = run_dir / EVAL_FILE
    if not path.is_file() and info["status"] == "running":
        warnings.warn(f"{path}: no eval rows yet (run is still running)", stacklevel=2)
        df = pd.DataFrame(columns=EVAL_COLUMNS)
    else:
        df = _read_csv(path, EVAL_COLUMNS)
    for col in ("env_steps", "return_mean", "normalized_score"):
        converted = pd.to_numeric(df[col], errors="coerce")
        if converted[df[col].notna()].isna().any():
            raise RunLoadError(f"{path}: column {col} holds non-numeric values")
        df[col] = converted
    if df["env_steps"].isna().any():
        raise RunLoadError(f"{path}: column env_steps has empty values")
    twice = df.duplicated(["env_steps", "task"], keep=False)
    if twice.any():
        first = df.loc[twice].iloc[0]
        raise RunLoadError(f"{path}: {int(twice.sum())} rows repeat an (env_steps, task), e.g. "
                           f"({int(first['env_steps'])}, {first['task']}); were two processes writing this run?")
    df = df.rename(columns={"return_mean": "return"})
    df["normalized_score"] = _normalize(df["task"], df["return"], df["normalized_score"])
    df["max_normalized"] = [max_normalized_score(t, r) if t in GAMES else np.nan
                            for t, r in zip(df["task"], df["return"])]  # DMControl: return / 1000
    for col in reversed(RUN_COLUMNS):
        df.insert(0, col, info[col])
    df["task"] = df["task"].astype(str)
    return df.sort_values(["task", "env_steps"], ignore_index=True)


def load_train(run_dir: str | Path) -> pd.DataFrame:
    """One run's training-loss rows (task is a game or "all"), tagged with the run's identity."""
    run_dir = Path(run_dir)
    info = load_run_info(run_dir)
    df = _read_csv(run_dir / TRAIN_FILE, TRAIN_COLUMNS)
    for col in reversed(RUN_COLUMNS):
        df.insert(0, col, info[col])
    return df


def _unique_run_ids(infos: list[dict[str, Any]]) -> None:
    """Give runs that share a name (two sweeps both have `nl4_s0`) distinct `run` identifiers.

    Each of them is then named by its folder's path relative to the common parent of their
    parent folders (e.g. `sweepA/runs/nl4_s0`); runs with a name of their own keep it.
    """
    by_name: dict[str, list[dict[str, Any]]] = {}
    for info in infos:
        by_name.setdefault(info["run"], []).append(info)
    for same in by_name.values():
        if len(same) > 1:
            dirs = [Path(info["path"]).resolve() for info in same]
            common = Path(os.path.commonpath([d.parent for d in dirs]))
            for info, run_dir in zip(same, dirs):
                info["run"] = run_dir.relative_to(common).as_posix()


def load_runs(paths: str | Path | Iterable[str | Path]) -> Runs:
    """Load run folders and sweep folders (searched recursively for run.json) into one `Runs`."""
    roots = [Path(paths)] if isinstance(paths, (str, Path)) else [Path(p) for p in paths]
    infos: list[dict[str, Any]] = []
    manifests: dict[str, dict[str, Any]] = {}
    seen: dict[Path, Path] = {}
    for root in roots:
        if (root / MANIFEST_FILE).is_file():
            manifests[str(root)] = read_json(root / MANIFEST_FILE, strict=True)
        run_dirs = find_run_dirs(root)
        if not run_dirs:
            raise RunLoadError(f"{root}: no {RUN_FILE} found at or below this folder")
        for run_dir in run_dirs:
            key = run_dir.resolve()
            if key in seen:
                raise RunLoadError(f"run folder {key} appears twice: {seen[key]} and {run_dir}")
            seen[key] = run_dir
            infos.append(load_run_info(run_dir))
    _unique_run_ids(infos)
    evals = [load_eval(info["path"], info) for info in infos]
    eval_df = pd.concat(evals, ignore_index=True)
    eval_df = eval_df.astype({"nlayer": int, "params": int, "seed": int, "env_steps": "int64"})
    runs_df = pd.DataFrame(infos).sort_values(["nlayer", "seed", "run"], ignore_index=True)
    return Runs(runs=runs_df, eval=eval_df, manifests=manifests)


def load_runs_or_exit(parser: argparse.ArgumentParser, paths: Iterable[str | Path]) -> Runs:
    """`load_runs` for a CLI: a RunLoadError exits with code 2 and one line naming the file."""
    try:
        return load_runs(paths)
    except RunLoadError as e:
        parser.exit(2, f"{parser.prog}: error: {' '.join(str(e).split())}\n")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description="Summarize run folders or sweep folders.")
    parser.add_argument("paths", nargs="+", help="run folders or sweep folders")
    parser.add_argument("--eval-csv", help="also write the tidy eval rows to this CSV")
    args = parser.parse_args(argv)
    loaded = load_runs_or_exit(parser, args.paths)
    cols = ["run", "nlayer", "params", "seed", "suite", "status", "env_steps_total",
            "last_normalized_mean"]
    print(loaded.runs[cols].to_string(index=False))
    if args.eval_csv:
        write_csv_atomic(loaded.eval, args.eval_csv)
        print(f"wrote {args.eval_csv}")


if __name__ == "__main__":
    main()
