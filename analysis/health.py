"""The learning-health signals of runs over updates: one figure per run, threshold crossings marked.

    python -m analysis.health RUN [RUN ...] [--out DIR] [--signals latent_gap acting_error ...]
    python -m analysis.health RUN [RUN ...] --conflict FIGURE    # the multitask gradient conflict of runs, side by side

Reads each run's ``metrics/health.csv`` (``unizero_mt.health``), draws one panel per signal with a line per
task (``all`` dashed), the signal's warning threshold as a grey line from the update it applies, and the
points past it in red. Writes ``<run name>_health.png`` and the signals in wide form (``_health.csv``) into
``--out`` (default: each run's own folder). The notebooks read ``load_health``.
"""
from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import pandas as pd
from matplotlib.figure import Figure

from analysis.plotting import group_colors, save_figure
from unizero_mt.atomic_io import write_csv_atomic
from unizero_mt.health import THRESHOLDS
from unizero_mt.run_files import HEALTH_FILE, RunFolderError, find_run_dirs, read_config

SIGNALS = ("latent_gap", "value_gap", "acting_error", "latent_cosine", "latent_rank", "dormant", "grad_cosine",
           "grad_share", "value_error", "visit_entropy", "prior_agreement")


def load_health(run_dir: str | Path) -> pd.DataFrame:
    """One run's health.csv (update, env_steps, task, signal, value); RunFolderError naming it when missing."""
    path = Path(run_dir) / HEALTH_FILE
    if not path.is_file():
        raise RunFolderError(f"{path}: no health signals (runs from before they were logged have none)")
    return pd.read_csv(path)


def crossings(health: pd.DataFrame) -> pd.DataFrame:
    """The rows whose signal is past its warning threshold (``unizero_mt.health.THRESHOLDS``)."""
    past = [health.index[(health["signal"] == name) & health.apply(
        lambda r: t.crossed(float(r["value"]), int(r["update"])), axis=1)] for name, t in THRESHOLDS.items()
        if (health["signal"] == name).any()]
    return health.loc[[i for part in past for i in part]]


def plot_health(health: pd.DataFrame, title: str, signals: list[str]) -> Figure:
    present = [s for s in signals if (health["signal"] == s).any()]
    if not present:
        raise ValueError(f"none of the signals {', '.join(signals)} is in the run's health.csv")
    ncols = min(3, len(present))
    nrows = math.ceil(len(present) / ncols)
    fig = Figure(figsize=(4.2 * ncols, 2.8 * nrows + 0.6), layout="constrained")
    axes = fig.subplots(nrows, ncols, squeeze=False)
    tasks = sorted(t for t in health["task"].unique() if t != "all")
    colors = group_colors([*tasks, "all"])
    bad = crossings(health)
    for ax, name in zip(axes.flat, present):
        rows = health[health["signal"] == name]
        for task, line in rows.groupby("task", sort=True):
            ax.plot(line["update"], line["value"], color=colors[task], linestyle="--" if task == "all" else "-",
                    label=task, linewidth=1.2)
        marked = bad[bad["signal"] == name]
        if not marked.empty:
            ax.scatter(marked["update"], marked["value"], color="red", s=14, zorder=3, label="past threshold")
        threshold = THRESHOLDS.get(name)
        if threshold is not None:
            ax.axhline(threshold.bound, color="gray", linewidth=0.8, linestyle=":")
            if 0 < threshold.after_updates <= rows["update"].max():
                ax.axvline(threshold.after_updates, color="gray", linewidth=0.5, alpha=0.5)
        ax.set_title(name, fontsize=10)
        ax.set_xlabel("updates")
        ax.grid(alpha=0.3)
    for ax in axes.flat[len(present):]:
        fig.delaxes(ax)
    handles, labels = {}, {}
    for ax in fig.axes:
        for h, label in zip(*ax.get_legend_handles_labels()):
            handles.setdefault(label, h)
            labels.setdefault(label, label)
    fig.legend(list(handles.values()), list(labels.values()), loc="outside lower center",
               ncols=min(len(labels), 6), frameon=False)
    fig.suptitle(title)
    return fig


def plot_conflict(healths: dict[str, pd.DataFrame], games: dict[str, list[str]]) -> Figure:
    """Per run (a column each): the cosine between per-task gradients on the shared parameters (every pair, named
    by ``games[run]``, the suite's order that ``grad_cosine_<i>_<j>`` indexes, and their mean in black) and each
    task's share of the gradient norms, over updates."""
    fig = Figure(figsize=(4.2 * len(healths), 5.2), layout="constrained")
    axes = fig.subplots(2, len(healths), squeeze=False, sharey="row")
    for col, (name, health) in enumerate(healths.items()):
        pairs = sorted(s for s in health["signal"].unique() if s.startswith("grad_cosine_"))
        if not pairs:
            raise ValueError(f"{name}: no per-task gradient cosines (a single-task run, or one from before them)")
        cos_ax, share_ax = axes[0, col], axes[1, col]
        for pair in pairs:
            line = health[health["signal"] == pair]
            i, j = (int(k) for k in pair.removeprefix("grad_cosine_").split("_"))
            label = f"{games[name][i].removeprefix('MinAtar')} / {games[name][j].removeprefix('MinAtar')}"
            cos_ax.plot(line["update"], line["value"], lw=1, alpha=0.6, label=label)
        mean = health[health["signal"] == "grad_cosine"]
        cos_ax.plot(mean["update"], mean["value"], color="black", lw=2, label="mean")
        cos_ax.axhline(0, color="gray", lw=0.8, ls=":")
        cos_ax.set_title(name, fontsize=9)
        shares = health[health["signal"] == "grad_share"]
        for task, line in shares.groupby("task", sort=True):
            share_ax.plot(line["update"], line["value"], label=task)
        share_ax.set_xlabel("updates")
        for ax in (cos_ax, share_ax):
            ax.grid(alpha=0.3)
        cos_ax.legend(fontsize=7, frameon=False)
        share_ax.legend(fontsize=7, frameon=False)
    axes[0, 0].set_ylabel("cosine of per-task gradients")
    axes[1, 0].set_ylabel("share of gradient norms")
    return fig


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m analysis.health", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("paths", nargs="+", help="run folders or folders of runs")
    parser.add_argument("--out", help="folder for the figures and CSVs (default: each run's folder)")
    parser.add_argument("--signals", nargs="+", default=list(SIGNALS), help="panels, in order")
    parser.add_argument("--conflict", help="instead: one figure (this stem) of the runs' gradient conflict")
    args = parser.parse_args(argv)
    try:
        runs = [run for path in args.paths for run in find_run_dirs(path)]
        if args.conflict:
            games = {run.name: list(read_config(run).get("tasks", {}).get("games", [])) for run in runs}
            for path in save_figure(plot_conflict({run.name: load_health(run) for run in runs}, games), args.conflict):
                print(f"wrote {path}")
            return
        for run in runs:
            health = load_health(run)
            out = Path(args.out) if args.out else run
            wide = health.pivot_table(index=["update", "env_steps", "task"], columns="signal", values="value")
            paths = [write_csv_atomic(wide.reset_index(), out / f"{run.name}_health.csv")]
            paths += save_figure(plot_health(health, run.name, args.signals), out / f"{run.name}_health")
            for row in crossings(health).itertuples():
                print(f"{run.name}: {row.signal} of {row.task} is {row.value:.4g} at update {row.update}")
            for path in paths:
                print(f"wrote {path}")
    except (RunFolderError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        sys.exit(2)


if __name__ == "__main__":
    main()
