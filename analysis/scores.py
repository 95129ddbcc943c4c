"""Normalized scores and their aggregates across games, with bootstrap confidence intervals.

A suite is normalized one way, the rule the training log uses too (`unizero_mt.tasks.normalization`):
human-normalized, (score - random) / (human - random), where every game has a human reference (Atari);
return / 1000 for DMControl, whose tasks have no human reference and score raw returns in [0, 1000];
random-normalized, (score - random) / |random|, otherwise (MinAtar).

Aggregates follow rliable (Agarwal et al., 2021): with scores x[run, task],
mean = mean over tasks of the per-task mean over runs, median = median over tasks of the
per-task means, IQM = the 25%-trimmed mean of all (run, task) scores. Confidence intervals
come from a stratified bootstrap: runs are resampled with replacement within each task.
"""
from __future__ import annotations

import argparse
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
from scipy import stats

from unizero_mt.tasks.normalization import MAX_RETURN, NORMALIZATIONS, Normalization, suite_normalization
from unizero_mt.tasks.registry import GAMES

METRICS: tuple[str, ...] = ("mean", "median", "iqm")
PAPER_TABLE = Path(__file__).parent / "data" / "paper_atari100k.csv"
REFERENCE_COLUMNS = ("random", "human")

# dm_control's own "domain-task" spelling (``cartpole-swingup``, as TD-MPC2's and DreamerV3's score tables write
# it) of each DMControl task the registry names domain_task.
ALIASES: dict[str, str] = {info.ale_id: name for name, info in GAMES.items() if info.kind == "dmc"}


def canonical_game(game: str) -> str:
    """The registry's name of ``game``: a DMControl ``domain-task`` alias becomes ``domain_task``."""
    return ALIASES.get(game, game)


def normalization_for(games: Sequence[str]) -> Normalization:
    """``suite_normalization`` of games whose DMControl names may be written ``domain-task`` (``ALIASES``)."""
    return suite_normalization([canonical_game(g) for g in games])


def describe_score(score: str) -> str:
    """One line that says which normalization a score column holds (for CLI output)."""
    norm = NORMALIZATIONS.get(score)
    return f"score: {score} ({norm.formula})" if norm else f"score: {score} (not normalized)"


@dataclass(frozen=True)
class Estimate:
    """A point estimate with the bounds of its confidence interval."""

    value: float
    low: float
    high: float


def _check_metric(metric: str) -> None:
    if metric not in METRICS:
        raise ValueError(f"unknown metric {metric!r}; known: {', '.join(METRICS)}")


def _aggregate_batch(per_task: Sequence[np.ndarray], metric: str) -> np.ndarray:
    """Aggregate per-task score arrays of shape [batch, runs_in_task] into shape [batch]."""
    if metric == "iqm":
        return stats.trim_mean(np.concatenate(per_task, axis=1), 0.25, axis=1)
    task_means = np.stack([x.mean(axis=1) for x in per_task], axis=1)
    return task_means.mean(axis=1) if metric == "mean" else np.median(task_means, axis=1)


def _as_strata(scores_by_task: Mapping[str, Sequence[float] | np.ndarray]) -> list[np.ndarray]:
    if not scores_by_task:
        raise ValueError("no tasks to aggregate")
    strata = []
    for task in sorted(scores_by_task):
        x = np.asarray(scores_by_task[task], dtype=float).ravel()
        if x.size == 0 or np.isnan(x).any():
            raise ValueError(f"task {task!r} has no scores or NaN scores")
        strata.append(x)
    return strata


def aggregate(scores_by_task: Mapping[str, Sequence[float] | np.ndarray], metric: str) -> float:
    """One aggregate ("mean", "median" or "iqm") of scores given per task (one per run)."""
    _check_metric(metric)
    strata = _as_strata(scores_by_task)
    return float(_aggregate_batch([x[None, :] for x in strata], metric)[0])


def bootstrap_ci(scores_by_task: Mapping[str, Sequence[float] | np.ndarray], metric: str,
                 reps: int = 2000, confidence: float = 0.95, seed: int = 0) -> Estimate:
    """Aggregate with a percentile CI from resampling runs within each task (seeded)."""
    _check_metric(metric)
    strata = _as_strata(scores_by_task)
    rng = np.random.default_rng(seed)
    resampled = [x[rng.integers(0, x.size, size=(reps, x.size))] for x in strata]
    boot = _aggregate_batch(resampled, metric)
    tail = 100 * (1 - confidence) / 2
    low, high = np.percentile(boot, [tail, 100 - tail])
    return Estimate(aggregate(scores_by_task, metric), float(low), float(high))


def scores_by_task(df: pd.DataFrame, score: str = "normalized_score", task: str = "task",
                   run: str = "run") -> dict[str, np.ndarray]:
    """Per-task arrays of one score per run, from tidy rows with one row per (run, task)."""
    dupes = df.duplicated([run, task])
    if dupes.any():
        first = df.loc[dupes, [run, task]].iloc[0].tolist()
        raise ValueError(f"more than one row for (run, task) = {tuple(first)}; "
                         "pick one eval point per run first (e.g. scaling.scores_at)")
    clean = df.dropna(subset=[score])
    return {str(t): g[score].to_numpy(float) for t, g in clean.groupby(task)}


def aggregate_table(df: pd.DataFrame, by: Sequence[str] = (), metrics: Sequence[str] = METRICS,
                    score: str = "normalized_score", task: str = "task", run: str = "run",
                    reps: int = 2000, confidence: float = 0.95, seed: int = 0) -> pd.DataFrame:
    """Aggregates with CIs per group of `by` columns: one row per group and metric."""
    rows = []
    groups = df.groupby(list(by), sort=True) if by else [((), df)]
    for key, group in groups:
        key = key if isinstance(key, tuple) else (key,)
        per_task = scores_by_task(group, score=score, task=task, run=run)
        for metric in metrics:
            est = bootstrap_ci(per_task, metric, reps=reps, confidence=confidence, seed=seed)
            rows.append({**dict(zip(by, key)), "metric": metric, "value": est.value,
                         "low": est.low, "high": est.high,
                         "n_runs": group[run].nunique(), "n_tasks": len(per_task)})
    return pd.DataFrame(rows)


def default_score(eval_df: pd.DataFrame) -> str:
    """The column to plot: normalized_score where any task has one, else max_normalized (return / 1000)
    where every task is a DMControl task, else return.

    Games without a human reference (MinAtar, DMControl) have no human-normalized score.
    """
    if eval_df["normalized_score"].notna().any():
        return "normalized_score"
    if "max_normalized" in eval_df.columns and normalization_for(sorted(set(eval_df["task"]))) is MAX_RETURN:
        return "max_normalized"
    return "return"


def normalize_table(df: pd.DataFrame, score_columns: Sequence[str],
                    game_column: str = "game") -> pd.DataFrame:
    """Normalized copy of `score_columns`, by the suite's rule (`table_normalization`) with the registry's
    reference scores."""
    norm = table_normalization(df, game_column)
    out = df[[game_column]].copy()
    for col in score_columns:
        out[col] = [norm.score(g, float(v)) for g, v in zip(df[game_column], df[col])]
    return out


def table_normalization(df: pd.DataFrame, game_column: str = "game") -> Normalization:
    """The normalization of a score table's games (`normalization_for`)."""
    return normalization_for(sorted(set(df[game_column])))


def _reference_mismatches(df: pd.DataFrame, game_column: str) -> list[str]:
    """Games whose random/human columns in the file disagree with the registry."""
    bad = []
    for _, row in df.iterrows():
        info = GAMES[row[game_column]]
        for col, ref in zip(REFERENCE_COLUMNS, (info.random_score, info.human_score)):
            if col in df.columns and ref is not None and not np.isclose(float(row[col]), ref):
                bad.append(f"{row[game_column]} {col}={row[col]} (registry: {ref})")
    return bad


def _non_finite(df: pd.DataFrame, score_columns: Sequence[str], game_column: str) -> list[str]:
    """'row N (game): column=value' for every blank, NaN or infinite score cell (rows numbered as in the file)."""
    cells = []
    for col in score_columns:
        values = pd.to_numeric(df[col], errors="coerce")
        for i in np.flatnonzero(~np.isfinite(values.to_numpy(float))):
            raw = df[col].iloc[i]
            shown = "blank" if pd.isna(raw) else f"{raw!s}"
            cells.append(f"row {i + 2} ({df[game_column].iloc[i]}): {col} is {shown}")
    return cells


def summarize_csv(path: str | Path, score_columns: Sequence[str] | None = None,
                  game_column: str = "game", reps: int = 2000,
                  seed: int = 0, drop_non_finite: bool = False) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Per-game normalized scores (mean over repeated rows) and aggregates per score column.

    The aggregates' ``normalization`` column names how the scores were normalized (`table_normalization`).
    Rows that repeat a game count as runs: the aggregates then get bootstrap CIs. A blank or
    infinite score is an error naming its rows, unless ``drop_non_finite`` leaves those cells out.
    """
    if Path(path).is_dir():
        raise ValueError(f"{path}: is a directory, not a CSV (run and sweep folders go to analysis.curves "
                         "or analysis.scaling)")
    df = pd.read_csv(path)
    if game_column not in df.columns:
        raise ValueError(f"{path}: no {game_column!r} column (columns: {', '.join(df.columns)})")
    df[game_column] = df[game_column].map(canonical_game)  # rows come out under the registry's names
    if score_columns is None:
        skip = {game_column, *REFERENCE_COLUMNS}
        score_columns = [c for c in df.columns
                         if c not in skip and pd.api.types.is_numeric_dtype(df[c])]
    missing = [c for c in score_columns if c not in df.columns]
    if missing or not score_columns:
        raise ValueError(f"{path}: score column(s) {', '.join(missing) or '(none numeric)'} "
                         f"not found (columns: {', '.join(df.columns)})")
    bad = _non_finite(df, score_columns, game_column)
    if bad and not drop_non_finite:
        raise ValueError(f"{path}: {len(bad)} score cell(s) are blank or not finite: {'; '.join(bad[:10])}"
                         f"{'; ...' if len(bad) > 10 else ''} (--drop-non-finite leaves them out)")
    for cell in bad:
        print(f"warning: {path}: left out {cell}", file=sys.stderr)
    df = df.assign(**{c: pd.to_numeric(df[c], errors="coerce").where(lambda v: np.isfinite(v)) for c in score_columns})
    try:
        normalized = normalize_table(df, score_columns, game_column)
    except ValueError as e:
        raise ValueError(f"{path}: {e}") from None
    for line in _reference_mismatches(df, game_column):
        print(f"warning: {path}: {line}", file=sys.stderr)
    per_game = normalized.groupby(game_column, sort=False).mean()
    normalized["_run"] = normalized.groupby(game_column).cumcount()
    rows = []
    for col in score_columns:
        per_task = scores_by_task(normalized, score=col, task=game_column, run="_run")
        for metric in METRICS:
            est = bootstrap_ci(per_task, metric, reps=reps, seed=seed)
            rows.append({"score": col, "metric": metric, "value": est.value,
                         "low": est.low, "high": est.high, "normalization": table_normalization(df, game_column).name})
    return per_game, pd.DataFrame(rows)


def _format_aggregates(agg: pd.DataFrame, with_ci: bool) -> pd.DataFrame:
    def cell(r: pd.Series) -> str:
        return f"{r.value:.3f} [{r.low:.3f}, {r.high:.3f}]" if with_ci else f"{r.value:.3f}"

    agg = agg.assign(cell=agg.apply(cell, axis=1))
    table = agg.pivot(index="metric", columns="score", values="cell")
    table = table.loc[list(METRICS), agg["score"].unique()]
    table.index.name = table.columns.name = None
    return table


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        description="Normalized scores per game (human-normalized; return / 1000 for DMControl) and their "
                    "mean/median/IQM across games.")
    parser.add_argument("csv", nargs="?", default=str(PAPER_TABLE),
                        help="CSV with a game column and score columns (default: the paper's table)")
    parser.add_argument("--score-column", action="append", dest="score_columns",
                        help="score column to use (repeatable; default: every numeric column "
                             "except random and human)")
    parser.add_argument("--game-column", default="game")
    parser.add_argument("--reps", type=int, default=2000, help="bootstrap resamples")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--drop-non-finite", action="store_true",
                        help="leave out blank or infinite score cells (each is named on stderr) instead of failing")
    args = parser.parse_args(argv)
    try:
        per_game, agg = summarize_csv(args.csv, args.score_columns, args.game_column,
                                      reps=args.reps, seed=args.seed, drop_non_finite=args.drop_non_finite)
    except (ValueError, OSError) as e:
        parser.exit(2, f"error: {e}\n")
    with_ci = bool((agg["high"] > agg["low"]).any())
    norm = next(n for n in NORMALIZATIONS.values() if n.name == agg["normalization"].iloc[0])
    print(f"normalization: {norm.formula}")
    print("normalized score per game")
    per_game.index.name = None
    print(per_game.to_string(float_format=lambda v: f"{v:.3f}"))
    print()
    print("aggregate across games" + (" [95% stratified-bootstrap CI]" if with_ci else ""))
    print(_format_aggregates(agg, with_ci).to_string())


if __name__ == "__main__":
    main()
