"""The learning-health signals of runs over updates: one figure per run, threshold crossings marked.

    python -m analysis.health RUN [RUN ...] [--out DIR] [--signals latent_gap acting_error ...]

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
from unizero_mt.run_files import HEALTH_FILE, RunFolderError, find_run_dirs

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


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m analysis.health", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("paths", nargs="+", help="run folders or folders of runs")
    parser.add_argument("--out", help="folder for the figures and CSVs (default: each run's folder)")
    parser.add_argument("--signals", nargs="+", default=list(SIGNALS), help="panels, in order")
    args = parser.parse_args(argv)
    try:
        runs = [run for path in args.paths for run in find_run_dirs(path)]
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
