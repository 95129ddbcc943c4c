"""Aggregate normalized score at a fixed env-step budget (or at the end) vs model size.

Each run contributes one score per task (its score at the budget, or its last eval);
the aggregates and their stratified-bootstrap CIs are taken over runs per model size.
"""
from __future__ import annotations

import argparse
import warnings
from collections.abc import Sequence
from pathlib import Path

import pandas as pd
from matplotlib.figure import Figure
from matplotlib.ticker import EngFormatter
from matplotlib.transforms import ScaledTranslation

from analysis.curves import KEYS, METRIC_TITLES, interpolate, scored_rows
from analysis.plotting import save_figure, score_label
from analysis.runs import load_runs_or_exit
from analysis.scores import METRICS, aggregate_table, default_score, describe_score
from unizero_mt.atomic_io import write_csv_atomic

X_LABELS = {"nlayer": "transformer layers (nlayer)", "params": "parameters"}


def scores_at(eval_df: pd.DataFrame, env_steps: float | None = None,
              score: str = "normalized_score") -> pd.DataFrame:
    """One score per (run, task): interpolated at `env_steps`, or the last eval when None.

    Rows without a score are ignored; runs that have not reached the budget on a task are
    left out, with a warning naming them.
    """
    keys = [k for k in KEYS if k in eval_df.columns]
    eval_df = scored_rows(eval_df, score)
    if env_steps is None:
        last = eval_df.sort_values("env_steps").groupby(["run", "task"], sort=True).tail(1)
        return last[[*keys, "env_steps", score]].sort_values(["run", "task"], ignore_index=True)
    at = interpolate(eval_df, [env_steps], score=score)
    short = at[at[score].isna()]
    if not short.empty:
        names = sorted({f"{r}/{t}" for r, t in zip(short["run"], short["task"])})
        shown = ", ".join(names[:8]) + (f" and {len(names) - 8} more" if len(names) > 8 else "")
        warnings.warn(f"left out (run/task) not evaluated up to {env_steps:g} env steps: {shown}",
                      stacklevel=2)
    return at.dropna(subset=[score]).reset_index(drop=True)


def scaling_table(eval_df: pd.DataFrame, env_steps: float | None = None,
                  by: Sequence[str] = ("nlayer", "params"), metrics: Sequence[str] = METRICS,
                  score: str = "normalized_score", reps: int = 2000,
                  seed: int = 0) -> pd.DataFrame:
    """Per model size (`by`) and metric: aggregate score with its 95% CI, runs and tasks counted."""
    table = aggregate_table(scores_at(eval_df, env_steps, score), by=by, metrics=metrics,
                            score=score, reps=reps, seed=seed)
    table["env_steps"] = "final" if env_steps is None else env_steps
    table["score"] = score
    return table


def plot_scaling(table: pd.DataFrame, title: str | None = None) -> Figure:
    """Score vs nlayer and vs parameter count: one line per metric, 95% CIs as error bars.

    `table` is what `scaling_table` returns.
    """
    xs = [x for x in X_LABELS if x in table.columns]
    metrics = [m for m in METRICS if m in set(table["metric"])]
    fig = Figure(figsize=(4.4 * len(xs), 3.6), layout="constrained")
    axes = fig.subplots(1, len(xs), squeeze=False)[0]
    for ax, x in zip(axes, xs):
        for i, metric in enumerate(metrics):
            rows = table[table["metric"] == metric].sort_values(x)
            shift = ScaledTranslation(6 * (i - (len(metrics) - 1) / 2) / 72, 0,
                                      fig.dpi_scale_trans)
            transform = ax.transData + shift
            (line,) = ax.plot(rows[x], rows["value"], marker="o", markersize=5,
                              label=METRIC_TITLES[metric], transform=transform)
            ax.errorbar(rows[x], rows["value"], fmt="none", ecolor=line.get_color(),
                        yerr=[rows["value"] - rows["low"], rows["high"] - rows["value"]],
                        transform=transform)
            for y in ("low", "high"):  # shifted artists do not update the data limits
                ax.update_datalim(rows[[x, y]].to_numpy(float))
        ax.set_xlabel(X_LABELS[x])
        ax.grid(alpha=0.3)
        if x == "params":
            ax.set_xscale("log")
            ax.xaxis.set_major_formatter(EngFormatter(sep=""))
            ax.xaxis.set_minor_formatter(EngFormatter(sep=""))
        else:
            ax.set_xticks(sorted(table[x].unique()))
        ax.autoscale_view()
    axes[0].set_ylabel(score_label(table["score"].iloc[0]))
    axes[-1].legend(frameon=False)
    budget = table["env_steps"].iloc[0]
    at = "final evaluation" if budget == "final" else f"{float(budget):,.0f} env steps"
    fig.suptitle(title or f"Aggregate score at {at} (95% CI)")
    return fig


def write_scaling(eval_df: pd.DataFrame, out_dir: str | Path, env_steps: float | None = None,
                  score: str = "normalized_score", reps: int = 2000,
                  seed: int = 0) -> tuple[pd.DataFrame, Figure, list[Path]]:
    """The scaling table (CSV) and figure (PNG and PDF) into `out_dir`; returns both and the paths."""
    out = Path(out_dir)
    table = scaling_table(eval_df, env_steps, score=score, reps=reps, seed=seed)
    fig = plot_scaling(table)
    return table, fig, [write_csv_atomic(table, out / "scaling.csv"), *save_figure(fig, out / "scaling")]


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description="Aggregate normalized score vs model size.")
    parser.add_argument("paths", nargs="+", help="run folders or sweep folders")
    parser.add_argument("--out", required=True, help="folder for the figure and CSV")
    parser.add_argument("--env-steps", type=float,
                        help="env-step budget per task (default: each run's last eval)")
    parser.add_argument("--score", help="score column (default: normalized_score, max_normalized "
                                         "(return / 1000) for DMControl, else return)")
    parser.add_argument("--reps", type=int, default=2000, help="bootstrap resamples")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    eval_df = load_runs_or_exit(parser, args.paths).eval
    score = args.score or default_score(eval_df)
    print(describe_score(score))
    table, _, paths = write_scaling(eval_df, args.out, args.env_steps, score, args.reps, args.seed)
    print(table.to_string(index=False, float_format=lambda v: f"{v:.3f}"))
    for path in paths:
        print(f"wrote {path}")


if __name__ == "__main__":
    main()
