"""Normalized score vs env steps: small multiples per game and aggregates with CI bands.

Runs evaluate at their own env steps, so each (run, task) curve is linearly interpolated
onto a common grid of env steps first; a run counts at a grid point only inside the range
it has evaluated (no extrapolation).
"""
from __future__ import annotations

import argparse
import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.ticker import EngFormatter

from analysis.plotting import group_colors, group_label, save_figure, score_label
from analysis.runs import RUN_COLUMNS, load_runs_or_exit
from analysis.scores import METRICS, bootstrap_ci, default_score, describe_score
from unizero_mt.atomic_io import write_csv_atomic
from unizero_mt.tasks.registry import GAMES

KEYS = [*RUN_COLUMNS, "task"]
METRIC_TITLES = {"mean": "Mean", "median": "Median", "iqm": "IQM"}


def step_grid(eval_df: pd.DataFrame, num_points: int = 100) -> np.ndarray:
    """The observed eval steps when there are few, else `num_points` evenly spaced steps."""
    steps = np.unique(eval_df["env_steps"].to_numpy(float))
    if steps.size <= num_points:
        return steps
    return np.linspace(steps[0], steps[-1], num_points)


def scored_rows(eval_df: pd.DataFrame, score: str = "normalized_score") -> pd.DataFrame:
    """The eval rows that have a `score` value; raises ValueError when there are none."""
    scored = eval_df.dropna(subset=[score])
    if scored.empty:
        raise ValueError(f"no eval rows with a {score} value; games without a human reference "
                         "have no normalized score, use score='return' for them")
    return scored


def interpolate(eval_df: pd.DataFrame, steps: Sequence[float] | np.ndarray,
                score: str = "normalized_score", extra_keys: Sequence[str] = ()) -> pd.DataFrame:
    """Each (run, task) curve's score at `steps`, NaN outside the steps that run evaluated.

    The identity columns (run, nlayer, ..., task) and `extra_keys` are kept on every row.
    Rows without a score (e.g. games with no human reference) are left out.
    """
    steps = np.asarray(steps, dtype=float)
    keys = list(dict.fromkeys(k for k in [*KEYS, *extra_keys] if k in eval_df.columns))
    points = scored_rows(eval_df, score).groupby([*keys, "env_steps"], as_index=False)[score].mean()
    parts = []
    for key, curve in points.groupby(keys, sort=True):
        x, y = curve["env_steps"].to_numpy(float), curve[score].to_numpy(float)
        part = pd.DataFrame({"env_steps": steps,
                             score: np.interp(steps, x, y, left=np.nan, right=np.nan)})
        for col, value in zip(keys, key):
            part[col] = value
        parts.append(part)
    return pd.concat(parts, ignore_index=True)[[*keys, "env_steps", score]]


def per_game_curves(eval_df: pd.DataFrame, group: str = "nlayer", score: str = "normalized_score",
                    num_points: int = 100, reps: int = 1000, seed: int = 0) -> pd.DataFrame:
    """Per group, task and step: mean score over runs with a bootstrap 95% CI."""
    grid = interpolate(eval_df, step_grid(eval_df, num_points), score, extra_keys=[group])
    grid = grid.dropna(subset=[score])
    rows = []
    for (g, task, step), cell in grid.groupby([group, "task", "env_steps"], sort=True):
        est = bootstrap_ci({task: cell[score]}, "mean", reps=reps, seed=seed)
        rows.append({group: g, "task": task, "env_steps": step, "value": est.value,
                     "low": est.low, "high": est.high, "n_runs": len(cell)})
    return pd.DataFrame(rows)


def aggregate_curves(eval_df: pd.DataFrame, group: str = "nlayer",
                     metrics: Sequence[str] = METRICS, score: str = "normalized_score",
                     num_points: int = 100, reps: int = 1000, seed: int = 0) -> pd.DataFrame:
    """Per group, metric and step: aggregate across tasks with a stratified-bootstrap 95% CI.

    A step counts only where every scored task of the group has at least one run evaluated,
    so the aggregate never silently changes its task set along the curve.
    """
    grid = interpolate(eval_df, step_grid(eval_df, num_points), score, extra_keys=[group])
    rows = []
    for g, group_df in grid.groupby(group, sort=True):
        n_tasks = group_df["task"].nunique()
        for step, cell in group_df.dropna(subset=[score]).groupby("env_steps"):
            per_task = {t: c[score].to_numpy() for t, c in cell.groupby("task")}
            if len(per_task) < n_tasks:
                continue
            for metric in metrics:
                est = bootstrap_ci(per_task, metric, reps=reps, seed=seed)
                rows.append({group: g, "metric": metric, "env_steps": step, "value": est.value,
                             "low": est.low, "high": est.high, "n_runs": cell["run"].nunique()})
    return pd.DataFrame(rows)


def _draw(ax: Axes, curves: pd.DataFrame, group: str, colors: dict) -> None:
    for g, line in curves.groupby(group, sort=True):
        ax.fill_between(line["env_steps"], line["low"], line["high"], color=colors[g],
                        alpha=0.2, linewidth=0)
        ax.plot(line["env_steps"], line["value"], color=colors[g], label=group_label(group, g),
                marker="o" if len(line) == 1 else None)
    ax.xaxis.set_major_formatter(EngFormatter(sep=""))
    ax.grid(alpha=0.3)


def plot_per_game(curves: pd.DataFrame, group: str = "nlayer", score: str = "normalized_score",
                  ncols: int | None = None, title: str | None = None) -> Figure:
    """Grid with one subplot per game (alphabetical) and one line per group, shared legend."""
    games = sorted(curves["task"].unique())
    ncols = min(ncols or (4 if len(games) <= 16 else 6), len(games))
    nrows = math.ceil(len(games) / ncols)
    fig = Figure(figsize=(3.2 * ncols, 2.5 * nrows + 0.6), layout="constrained")
    axes = fig.subplots(nrows, ncols, squeeze=False, sharex=True)
    colors = group_colors(sorted(curves[group].unique()))
    for ax, game in zip(axes.flat, games):
        _draw(ax, curves[curves["task"] == game], group, colors)
        if score == "return" and game in GAMES:
            ax.axhline(GAMES[game].random_score, color="gray", linestyle="--", linewidth=1, label="random policy")
        ax.set_title(game, fontsize=10)
    for ax in axes.flat[len(games):]:
        fig.delaxes(ax)
    fig.supylabel(score_label(score))
    for ax in axes.flat[max(0, len(games) - ncols):len(games)]:
        ax.set_xlabel("env steps")
        ax.xaxis.set_tick_params(labelbottom=True)
    handles, labels = fig.axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncols=min(len(labels), 6),
               frameon=False)
    if title:
        fig.suptitle(title)
    return fig


def plot_aggregate(curves: pd.DataFrame, group: str = "nlayer", score: str = "normalized_score",
                   title: str | None = None) -> Figure:
    """One subplot per aggregate metric, one line per group with its 95% CI band."""
    metrics = [m for m in METRICS if m in set(curves["metric"])]
    fig = Figure(figsize=(4.0 * len(metrics), 3.4), layout="constrained")
    axes = fig.subplots(1, len(metrics), squeeze=False)[0]
    colors = group_colors(sorted(curves[group].unique()))
    for ax, metric in zip(axes, metrics):
        _draw(ax, curves[curves["metric"] == metric], group, colors)
        ax.set_title(METRIC_TITLES[metric])
        ax.set_xlabel("env steps")
    axes[0].set_ylabel(score_label(score))
    axes[-1].legend(frameon=False)
    if title:
        fig.suptitle(title)
    return fig


def write_curves(eval_df: pd.DataFrame, out_dir: str | Path, group: str = "nlayer",
                 score: str = "normalized_score", num_points: int = 100, reps: int = 1000,
                 seed: int = 0) -> tuple[dict[str, Figure], list[Path]]:
    """Both curve figures (PNG and PDF) and their data (CSV) into `out_dir`.

    Returns the figures by file stem (`curves_per_game`, `curves_aggregate`) and the paths written.
    """
    out = Path(out_dir)
    games = per_game_curves(eval_df, group, score, num_points=num_points, reps=reps, seed=seed)
    agg = aggregate_curves(eval_df, group, score=score, num_points=num_points, reps=reps,
                           seed=seed)
    figures = {"curves_per_game": plot_per_game(games, group, score),
               "curves_aggregate": plot_aggregate(agg, group, score)}
    paths = [write_csv_atomic(games, out / "curves_per_game.csv"),
             write_csv_atomic(agg, out / "curves_aggregate.csv")]
    for stem, fig in figures.items():
        paths += save_figure(fig, out / stem)
    return figures, paths


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description="Normalized-score curves per game and aggregated.")
    parser.add_argument("paths", nargs="+", help="run folders or sweep folders")
    parser.add_argument("--out", required=True, help="folder for the figures and CSVs")
    parser.add_argument("--group", default="nlayer",
                        help="column that makes one line per value (nlayer, model_kind, run, seed, suite)")
    parser.add_argument("--score", help="score column (default: normalized_score, max_normalized "
                                         "(return / 1000) for DMControl, else return)")
    parser.add_argument("--num-points", type=int, default=100)
    parser.add_argument("--reps", type=int, default=1000, help="bootstrap resamples")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    eval_df = load_runs_or_exit(parser, args.paths).eval
    score = args.score or default_score(eval_df)
    print(describe_score(score))
    _, paths = write_curves(eval_df, args.out, args.group, score, args.num_points, args.reps,
                            args.seed)
    for path in paths:
        print(f"wrote {path}")


if __name__ == "__main__":
    main()
