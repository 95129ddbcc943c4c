"""What a run measures and reports: metrics rows, progress lines of long phases, and optional wandb.

The CSV files these rows go into, and their columns, belong to ``unizero_mt.run_files``.
"""
from __future__ import annotations

import time
from pathlib import Path
from typing import Any, Callable, Protocol

import numpy as np

from unizero_mt.tasks.normalization import suite_normalization
from unizero_mt.tasks.registry import human_normalized_score

_LOSS_COLUMNS = {"loss_total": "total", "loss_latent": "latent", "loss_reward": "reward", "loss_policy": "policy",
                 "loss_value": "value", "policy_entropy": "entropy"}  # train.csv column -> loss term


class Update(Protocol):
    """What a metrics row reads of one update (``learn.learner.UpdateResult``)."""

    skipped: bool  # non-finite: no optimizer step
    grad_norm: float
    terms: dict[str, np.ndarray]  # loss term name ("total" too) -> [T_own] per-task values


def fmt(value: float | None) -> str:
    return "-" if value is None else f"{value:.3f}"


def train_rows(update: int, env_steps: int, games: list[str], results: list[Update]) -> list[dict[str, Any]]:
    """One update phase: the mean of each loss term over its finite updates, one row per task, and an
    'all' row that also counts the phase's skipped updates (the only row when every update was skipped)."""
    ok = [r for r in results if not r.skipped]
    base = {"update": update, "env_steps": env_steps}
    everything = {**base, "task": "all", "skipped_updates": len(results) - len(ok)}
    if not ok:
        return [{**everything, **dict.fromkeys(_LOSS_COLUMNS, ""), "grad_norm": ""}]
    terms = {name: np.mean([r.terms[name] for r in ok], axis=0) for name in _LOSS_COLUMNS.values()}  # [T_own]
    rows = [{**base, "task": game, **{col: float(terms[t][k]) for col, t in _LOSS_COLUMNS.items()},
             "grad_norm": "", "skipped_updates": ""} for k, game in enumerate(games)]
    rows.append({**everything, **{col: float(terms[t].mean()) for col, t in _LOSS_COLUMNS.items()},
                 "grad_norm": float(np.mean([r.grad_norm for r in ok]))})
    return rows


def eval_rows(env_steps: int, returns: dict[str, np.ndarray], updates: int, wall_time_s: float) -> list[dict]:
    """One row per game of one evaluation."""
    return [{"env_steps": env_steps, "task": g, "return_mean": float(r.mean()), "return_std": float(r.std()),
             "episodes": len(r), "normalized_score": float(human_normalized_score(g, r.mean())), "updates": updates,
             "wall_time_s": round(wall_time_s, 1)} for g, r in returns.items()]


def eval_summary(rows: list[dict]) -> dict:
    """Normalized mean/median and returns of one evaluation's rows (one per game; CSV strings work too).

    The suite's games are normalized as analysis normalizes them (``tasks.normalization.suite_normalization``);
    ``normalization`` names how. eval.csv's ``normalized_score`` column stays human-normalized (NaN for games
    without a human reference).
    """
    tasks = [str(row["task"]) for row in rows]
    norm = suite_normalization(tasks)
    scores = np.array([float(norm.score(t, float(row["return_mean"]))) for t, row in zip(tasks, rows)])
    finite = scores[np.isfinite(scores)]  # a game whose score is undefined (a random score of 0) has none
    return {"normalized_mean": float(finite.mean()) if finite.size else None,
            "normalized_median": float(np.median(finite)) if finite.size else None,
            "normalization": norm.label,
            "returns": {row["task"]: float(row["return_mean"]) for row in rows}}


class Progress:
    """Progress of one phase (updates, an evaluation, a checkpoint write): a line every ``interval_s``
    and, when the phase ran that long, a last line with its time, so no long phase is silent."""

    def __init__(self, label: str, total: int, unit: str, interval_s: float, log: Callable[[str], None]):
        self.label, self.total, self.unit, self.interval_s, self.log = label, total, unit, interval_s, log
        self.start = self.last = time.monotonic()

    def step(self, done: int, note: str = "") -> None:
        now = time.monotonic()
        if now - self.last >= self.interval_s:
            self.last = now
            self.log(f"[{self.label}] {done}/{self.total} {self.unit}, {now - self.start:.1f} s{note}")

    def finish(self, summary: str) -> None:
        elapsed = time.monotonic() - self.start
        if elapsed >= self.interval_s:
            self.log(f"[{self.label}] {summary} in {elapsed:.1f} s")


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
