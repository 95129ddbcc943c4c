"""Learning-check figure and table: evaluation return against env steps, groups of runs side by side.

    python -m analysis.learning_check --group "before=docs/learning/minatar2_eval.csv" \
        --group "after=docs/learning/runs/s0/metrics/eval.csv,docs/learning/runs/s1/metrics/eval.csv" \
        --out docs/learning/minatar2

Each group is one or more eval.csv files (one per seed) of runs with the same settings. The
figure has one panel per game: every seed as a thin line, the group's mean as a thick one, and the
uniformly random policy's return (the registry's) as a dotted line. The table gives each group's
final and best evaluation per game, as the mean over seeds with every seed's value, and the final and
late returns (a seed's late return: the mean of its last two evaluations) with the 95% t-interval of the
mean over seeds; ``late_above_random`` says whether that interval lies above the random return.
"""
from __future__ import annotations

import argparse
from pathlib import Path

import pandas as pd
from matplotlib.figure import Figure

from analysis.plotting import group_colors, save_figure
from unizero_mt.atomic_io import write_csv_atomic
from unizero_mt.tasks.registry import GAMES


def read_groups(specs: list[str]) -> pd.DataFrame:
    """``LABEL=CSV[,CSV...]`` specs -> eval rows with ``group`` and ``seed`` (file index) columns."""
    parts = []
    for spec in specs:
        label, sep, files = spec.partition("=")
        if not sep or not files:
            raise SystemExit(f"--group {spec!r}: expected LABEL=CSV[,CSV...]")
        for seed, name in enumerate(files.split(",")):
            path = Path(name)
            if not path.is_file():
                raise SystemExit(f"--group {label}: {path}: no such file")
            rows = pd.read_csv(path)
            missing = {"env_steps", "task", "return_mean"} - set(rows.columns)
            if missing:
                raise SystemExit(f"{path}: not an eval.csv (missing columns {sorted(missing)})")
            parts.append(rows.assign(group=label, seed=seed))
    return pd.concat(parts, ignore_index=True)


def t_interval(values: pd.Series) -> tuple[float, float]:
    """The 95% t-interval of the mean of ``values`` (seeds as the units); NaN for one value."""
    from scipy import stats

    n = len(values)
    if n < 2:
        return float("nan"), float("nan")
    half = float(stats.t.ppf(0.975, n - 1)) * float(values.std(ddof=1)) / n ** 0.5
    return float(values.mean()) - half, float(values.mean()) + half


def summary_table(rows: pd.DataFrame) -> pd.DataFrame:
    """Per group and game: the final, late (last two evaluations) and best evaluation return, the mean over seeds
    with its 95% t-interval and each seed's value."""
    per_seed = rows.sort_values("env_steps").groupby(["group", "task", "seed"]).agg(
        final_steps=("env_steps", "last"), final=("return_mean", "last"), best=("return_mean", "max"),
        late=("return_mean", lambda v: v.iloc[-2:].mean()))
    out = per_seed.groupby(["group", "task"]).agg(
        seeds=("final", "size"), final_steps=("final_steps", "min"), final_mean=("final", "mean"),
        final_std=("final", "std"), late_mean=("late", "mean"), best_mean=("best", "mean"),
        final_per_seed=("final", lambda v: " / ".join(f"{x:.1f}" for x in v))).reset_index()
    for name in ("final", "late"):
        bounds = per_seed.groupby(["group", "task"])[name].apply(t_interval)
        out[f"{name}_low"] = [bounds[(g, t)][0] for g, t in zip(out["group"], out["task"])]
        out[f"{name}_high"] = [bounds[(g, t)][1] for g, t in zip(out["group"], out["task"])]
    out["random"] = [GAMES[t].random_score if t in GAMES else float("nan") for t in out["task"]]
    out["late_above_random"] = out["late_low"] > out["random"]
    return out


def plot(rows: pd.DataFrame) -> Figure:
    games = sorted(rows["task"].unique())
    groups = list(dict.fromkeys(rows["group"]))
    colors = group_colors(groups)
    fig = Figure(figsize=(4.2 * len(games), 3.4), layout="constrained")
    axes = fig.subplots(1, len(games), squeeze=False)[0]
    for ax, game in zip(axes, games):
        for group in groups:
            sel = rows[(rows["task"] == game) & (rows["group"] == group)]
            for _, seed in sel.groupby("seed"):
                ax.plot(seed["env_steps"], seed["return_mean"], color=colors[group], lw=0.8, alpha=0.45)
            mean = sel.groupby("env_steps")["return_mean"].mean()
            seeds = sel["seed"].nunique()
            ax.plot(mean.index, mean.to_numpy(), color=colors[group], lw=2.2,
                    label=f"{group} ({seeds} seed{'s' if seeds > 1 else ''})")
        if game in GAMES:
            ax.axhline(GAMES[game].random_score, color="grey", ls=":", lw=1.2, label="random policy")
        ax.set_title(game)
        ax.set_xlabel("env steps per task")
    axes[0].set_ylabel("evaluation return (8 greedy episodes)")
    axes[-1].legend(frameon=False, fontsize=8)
    return fig


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--group", action="append", required=True, help="LABEL=CSV[,CSV...] (repeatable)")
    parser.add_argument("--out", required=True, help="output stem: writes STEM_curves.png/.pdf and STEM_table.csv")
    args = parser.parse_args(argv)
    rows = read_groups(args.group)
    table = summary_table(rows)
    stem = Path(args.out)
    paths = save_figure(plot(rows), stem.parent / f"{stem.name}_curves")
    paths.append(write_csv_atomic(table, stem.parent / f"{stem.name}_table.csv"))
    print(table.to_string(index=False, float_format=lambda x: f"{x:.2f}"))
    for path in paths:
        print(f"wrote {path}")


if __name__ == "__main__":
    main()
