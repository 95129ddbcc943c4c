"""Multitask vs single-task and layer-count scaling from a sweep's run folders, in one command:

    python -m analysis.study sweeps/minatar_study --out docs/study

Each run's setting and group come from its own small files (run.json, config.yaml): a run on one
game is single-task, on several multitask; its group is the setting, nlayer and every other config
key that varies between runs of that setting (seeds and the games themselves excepted), so seeds
group without a manifest. Scores are human-normalized when every game has a human reference, return / 1000
when every game is a DMControl task, and random-normalized, (R - R_random) / R_random, otherwise (MinAtar).
Writes, as PNG, CSV and markdown:
IQM and mean curves, per-game curves, the final per-game table, scaling with nlayer and parameters,
the probability that UniZero multitask beats single-task, MuZero multitask and its own shallower
versions, and the t-SNE of the multitask model's latents.
"""
from __future__ import annotations

import argparse
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from analysis import curves, scaling, tsne
from analysis.plotting import save_figure, score_label
from analysis.runs import RunLoadError, load_runs, read_config
from analysis.scores import METRICS, aggregate_table, bootstrap_ci, normalization_for, scores_by_task
from analysis.stats import probability_of_improvement_ci
from unizero_mt.atomic_io import write_csv_atomic, write_text_atomic
from unizero_mt.run_files import RunFolderError, flatten_config
from unizero_mt.run_folder import RunFolder
from unizero_mt.tasks.normalization import RANDOM
from unizero_mt.tasks.registry import GAMES

MULTITASK, SINGLE_TASK = "multitask", "single-task"
UNIZERO = "unizero"
CURVE_METRICS = ("iqm", "mean")
# Keys that differ between runs of one group: the seed, the games, and how a run was executed.
_SAME_GROUP_KEYS = {"train.seed", "train.cpu_threads", "train.device", "train.resume", "model.nlayer",
                    "model.kind"}
_SAME_GROUP_PREFIXES = ("tasks.", "logging.")
FORMATS = ("png",)
LATENTS_FILE = "latents.npz"
_NLAYER = re.compile(r"\bnlayer=(\d+)\b")


@dataclass
class Study:
    """Loaded runs with their setting and group; ``eval`` has a ``score`` column for every row."""

    runs: pd.DataFrame  # one row per run: run, setting, group, nlayer, params, seed, games, path, ...
    eval: pd.DataFrame  # one row per run, task and eval point, with setting and group
    score: str  # normalized_score, max_normalized (DMControl) or random_normalized


def _model_kind(config: dict) -> str:
    """A run's world model (``model.kind``); runs from before MuZero existed are UniZero."""
    return str(config.get("model.kind", UNIZERO))


def _groups(runs: pd.DataFrame, configs: dict[str, dict[str, str]]) -> pd.Series:
    """`[<kind> ]<setting> nlayer=<n>[ <key>=<value> ...]` per run, with the keys that vary within the kind and
    setting; UniZero runs carry no kind prefix and MuZero runs no nlayer (a recurrent model has no layers)."""
    labels = pd.Series("", index=runs.index)
    for (kind, setting), members in runs.groupby(["kind", "setting"]):
        flat = [configs[r] for r in members["run"]]
        keys = sorted({k for c in flat for k in c})
        varying = [k for k in keys if k not in _SAME_GROUP_KEYS and not k.startswith(_SAME_GROUP_PREFIXES)
                   and len({c.get(k) for c in flat}) > 1]
        for index, run, nlayer in zip(members.index, members["run"], members["nlayer"]):
            extra = "".join(f" {k.split('.')[-1]}={configs[run].get(k)}" for k in varying)
            head = f"{setting} nlayer={nlayer}" if kind == UNIZERO else f"{kind} {setting}"
            labels[index] = head + extra
    return labels


def load_study(paths: str | Path | list[str | Path]) -> Study:
    """Runs and eval rows of sweep or run folders, tagged with setting and group, scored per the docstring."""
    loaded = load_runs(paths)
    runs = loaded.runs.copy()
    runs["setting"] = [SINGLE_TASK if len(games) == 1 else MULTITASK for games in runs["games"]]
    configs = {run: {k: str(v) for k, v in flatten_config(read_config(Path(path))).items()}  # str: hashable lists
               for run, path in zip(runs["run"], runs["path"])}
    runs["kind"] = [_model_kind(configs[run]) for run in runs["run"]]
    runs["group"] = _groups(runs, configs)
    evals = loaded.eval.merge(runs[["run", "setting", "kind", "group"]], on="run", validate="many_to_one")
    tasks = sorted(evals["task"].unique())
    unknown = [t for t in tasks if t not in GAMES]
    if unknown:
        raise RunLoadError(f"games without reference scores: {', '.join(unknown)}")
    norm = normalization_for(tasks)
    if norm is RANDOM:  # load_runs fills the other two: normalized_score and max_normalized (return / 1000)
        evals[norm.column] = [norm.score(t, r) for t, r in zip(evals["task"], evals["return"])]
        undefined = sorted(set(evals["task"][evals[norm.column].isna() & evals["return"].notna()]))
        if undefined:
            raise RunLoadError(f"{', '.join(undefined)}: random score is 0, so the random-normalized score of this "
                               "suite is undefined")
    return Study(runs=runs, eval=evals, score=norm.column)


def final_scores(study: Study) -> pd.DataFrame:
    """One row per (run, task) at its last evaluation: group, setting, return and score."""
    last = scaling.scores_at(study.eval, None, study.score)
    returns = scaling.scores_at(study.eval, None, "return")[["run", "task", "return"]]
    return (last.merge(returns, on=["run", "task"]).merge(study.runs[["run", "setting", "kind", "group"]], on="run")
            .sort_values(["group", "task", "seed"], ignore_index=True))


def per_game_table(final: pd.DataFrame, score: str, reps: int = 2000, seed: int = 0) -> pd.DataFrame:
    """Per group and game: mean final return and score over runs, each with a bootstrap 95% CI."""
    rows = []
    for (group, task), cell in final.groupby(["group", "task"], sort=True):
        row: dict[str, Any] = {"group": group, "task": task, "n_runs": len(cell)}
        for col in ("return", score):
            est = bootstrap_ci({task: cell[col]}, "mean", reps=reps, seed=seed)
            row.update({col: est.value, f"{col}_low": est.low, f"{col}_high": est.high})
        rows.append(row)
    return pd.DataFrame(rows)


def _depth(group: str) -> tuple[int, str] | None:
    """(nlayer, the label without it) of a group label that names an nlayer; None for one that does not."""
    match = _NLAYER.search(group)
    return (int(match.group(1)), _NLAYER.sub("", group)) if match else None


def comparison_pairs(final: pd.DataFrame) -> list[tuple[str, str]]:
    """The (X, Y) groups the study compares: each UniZero multitask group against each single-task group and
    against each multitask group of another world model (the paper's MT vs ST and UniZero vs MuZero), then
    each deeper UniZero multitask group against each shallower one that differs from it in nlayer alone."""
    kinds = final.groupby("group")[["kind", "setting"]].first()
    x_groups = sorted(kinds[(kinds["kind"] == UNIZERO) & (kinds["setting"] == MULTITASK)].index)
    y_groups = sorted(kinds[(kinds["setting"] == SINGLE_TASK)
                            | ((kinds["setting"] == MULTITASK) & (kinds["kind"] != UNIZERO))].index)
    depth = {g: _depth(g) for g in x_groups}
    deeper = [(x, y) for x in x_groups for y in x_groups if depth[x] and depth[y]
              and depth[x][1] == depth[y][1] and depth[x][0] > depth[y][0]]
    return [(x, y) for x in x_groups for y in y_groups] + deeper


def poi_table(final: pd.DataFrame, score: str, reps: int = 2000, seed: int = 0) -> pd.DataFrame:
    """P(X > Y) over the shared games of each pair of ``comparison_pairs``, with a stratified-bootstrap CI."""
    rows = []
    for x_group, y_group in comparison_pairs(final):
        x = scores_by_task(final[final["group"] == x_group], score=score)
        y = scores_by_task(final[final["group"] == y_group], score=score)
        shared = sorted(set(x) & set(y))
        if not shared:
            continue
        est = probability_of_improvement_ci({t: x[t] for t in shared}, {t: y[t] for t in shared},
                                            reps=reps, seed=seed)
        rows.append({"x": x_group, "y": y_group, "value": est.value, "low": est.low, "high": est.high,
                     "n_tasks": len(shared)})
    return pd.DataFrame(rows, columns=["x", "y", "value", "low", "high", "n_tasks"])


def plot_groups_per_game(table: pd.DataFrame, score: str) -> Figure:
    """One panel per game: every group's mean final score side by side, with its bootstrap 95% CI."""
    games = sorted(table["task"].unique())
    groups = sorted(table["group"].unique())
    fig = Figure(figsize=(2.2 + 1.1 * len(groups) * len(games) / 2, 3.6), layout="constrained")
    axes = np.atleast_1d(fig.subplots(1, len(games), sharey=False))
    colors = {g: f"C{i}" for i, g in enumerate(groups)}
    for ax, game in zip(axes, games):
        cells = table[table["task"] == game].set_index("group").reindex(groups)
        x = np.arange(len(groups))
        value = cells[score].to_numpy()
        err = np.stack([value - cells[f"{score}_low"].to_numpy(), cells[f"{score}_high"].to_numpy() - value])
        ax.bar(x, value, yerr=err, capsize=3, color=[colors[g] for g in groups])
        ax.axhline(0, color="gray", linewidth=0.8)
        ax.set_xticks(x, groups, rotation=60, ha="right", fontsize=7)
        ax.set_title(game, fontsize=9)
        ax.grid(alpha=0.3, axis="y")
    axes[0].set_ylabel(score_label(score))
    fig.suptitle("Final score per game and group (mean over seeds, 95% CI)", fontsize=10)
    return fig


def plot_poi(table: pd.DataFrame) -> Figure:
    """One row per compared pair: P(X > Y) with its 95% CI; 0.5 means no difference."""
    fig = Figure(figsize=(6.4, 1.2 + 0.45 * len(table)), layout="constrained")
    ax = fig.subplots()
    y = np.arange(len(table))[::-1]
    ax.errorbar(table["value"], y, xerr=[table["value"] - table["low"], table["high"] - table["value"]],
                fmt="o", capsize=4)
    ax.axvline(0.5, color="gray", linestyle="--", linewidth=1)
    ax.set_yticks(y, [f"{a}\n> {b}" for a, b in zip(table["x"], table["y"])], fontsize=8)
    ax.set_xlim(0, 1)
    ax.set_ylim(-0.6, len(table) - 0.4)
    ax.set_xlabel("P(X > Y): a run of X beats a run of Y on a game, mean over games")
    ax.set_title("Probability of improvement at the final evaluation (95% CI)", fontsize=10)
    ax.grid(alpha=0.3, axis="x")
    return fig


def plot_scaling_with_reference(eval_mt: pd.DataFrame, final: pd.DataFrame, score: str, reps: int,
                                seed: int) -> tuple[pd.DataFrame, Figure]:
    """Multitask score vs nlayer and parameters; each single-task group's aggregate as a dashed band."""
    table = scaling.scaling_table(eval_mt, None, metrics=CURVE_METRICS, score=score, reps=reps, seed=seed)
    fig = scaling.plot_scaling(table, title="Multitask aggregate at the final evaluation (95% CI)")
    single = final[final["setting"] == SINGLE_TASK]
    if single.empty:
        return table, fig
    reference = aggregate_table(single, by=["group"], metrics=CURVE_METRICS, score=score, reps=reps, seed=seed)
    for ax in fig.axes:
        colors = {line.get_label(): line.get_color() for line in ax.get_lines()}
        for row in reference.itertuples():
            color = colors.get(curves.METRIC_TITLES[row.metric], "gray")
            ax.axhline(row.value, color=color, linestyle="--", linewidth=1,
                       label=f"{row.group} ({curves.METRIC_TITLES[row.metric]})")
            ax.axhspan(row.low, row.high, color=color, alpha=0.1, linewidth=0)
    fig.axes[-1].legend(frameon=False, fontsize=7)
    return table, fig


def _markdown(df: pd.DataFrame) -> str:
    head = "| " + " | ".join(df.columns) + " |\n| " + " | ".join("---" for _ in df.columns) + " |\n"
    return head + "".join("| " + " | ".join(str(v) for v in row) + " |\n" for row in df.itertuples(index=False))


def _ci(value: float, low: float, high: float) -> str:
    return f"{value:.2f} [{low:.2f}, {high:.2f}]"


def results_markdown(study: Study, table: pd.DataFrame, aggregates: pd.DataFrame, poi: pd.DataFrame) -> str:
    """The tables of results.md: per-game final scores, aggregates per group, probability of improvement."""
    label = score_label(study.score).replace("\n", " ")
    games = pd.DataFrame({
        "group": table["group"], "game": table["task"], "runs": table["n_runs"],
        "return": [_ci(*r) for r in zip(table["return"], table["return_low"], table["return_high"])],
        label: [_ci(*r) for r in zip(table[study.score], table[f"{study.score}_low"],
                                     table[f"{study.score}_high"])]})
    agg = aggregates.pivot(index="group", columns="metric", values="cell")[list(METRICS)]
    steps = study.eval.groupby("run")["env_steps"].max()
    span = f"{steps.min():,}" if steps.min() == steps.max() else f"{steps.min():,}-{steps.max():,}"
    text = [f"Final evaluation of each run ({span} env steps per game); mean over runs "
            f"(seeds) with a bootstrap 95% CI; score: {label}.\n", "## Per game\n", _markdown(games),
            "\n## Aggregate across games (stratified bootstrap over runs)\n", _markdown(agg.reset_index())]
    if not poi.empty:
        cells = pd.DataFrame({"X": poi["x"], "Y": poi["y"], "games": poi["n_tasks"],
                              "P(X > Y)": [_ci(*r) for r in zip(poi["value"], poi["low"], poi["high"])]})
        text += ["\n## Probability of improvement (UniZero multitask X over single-task, MuZero multitask or "
                 "shallower UniZero multitask Y)\n",
                 _markdown(cells)]
    return "\n".join(text)


def _has_checkpoint(run_dir: Path) -> bool:
    try:
        return RunFolder(run_dir).resume_point()[0] is not None
    except RunFolderError:
        return False


def study_latents(study: Study, out: Path) -> dict[str, np.ndarray] | None:
    """Latents of the trained multitask model: rolled out from a checkpointed multitask run when there is one
    (the single-task groups' nlayer first, then the lowest seed), else the saved OUT/latents.npz."""
    mt = study.runs[(study.runs["setting"] == MULTITASK) & (study.runs["kind"] == UNIZERO)]
    st_nlayers = set(study.runs.loc[study.runs["setting"] == SINGLE_TASK, "nlayer"])
    order = mt.assign(other=~mt["nlayer"].isin(st_nlayers)).sort_values(["other", "nlayer", "seed", "run"])
    for path in order["path"]:
        if _has_checkpoint(Path(path)):
            latents = tsne.gather_latents(path)
            tsne.save_latents(latents, out / LATENTS_FILE)
            print(f"latents of {path} written to {out / LATENTS_FILE}")
            return latents
    if (out / LATENTS_FILE).is_file():
        return tsne.load_latents(out / LATENTS_FILE)
    return None


def write_study(paths: str | Path | list[str | Path], out: str | Path, reps: int = 2000, seed: int = 0,
                with_tsne: bool = True) -> dict[str, Figure]:
    """Every figure (PNG) and table (CSV, markdown) of the study into ``out``; returns the figures by stem."""
    out = Path(out)
    study = load_study(paths)
    score = study.score
    final = final_scores(study)
    figures: dict[str, Figure] = {}
    agg = curves.aggregate_curves(study.eval, "group", CURVE_METRICS, score, reps=reps, seed=seed)
    figures["curves"] = curves.plot_aggregate(agg, "group", score, title="Aggregate score vs env steps per game "
                                              "(95% stratified-bootstrap CI over runs)")
    games = curves.per_game_curves(study.eval, "group", score, reps=reps, seed=seed)
    figures["curves_per_game"] = curves.plot_per_game(games, "group", score)
    table = per_game_table(final, score, reps=reps, seed=seed)
    aggregates = aggregate_table(final, by=["group"], score=score, reps=reps, seed=seed)
    aggregates["cell"] = [_ci(*r) for r in zip(aggregates["value"], aggregates["low"], aggregates["high"])]
    poi = poi_table(final, score, reps=reps, seed=seed)
    figures["groups_per_game"] = plot_groups_per_game(table, score)
    for name, df in (("curves", agg), ("final_scores", final), ("final_per_game", table),
                     ("final_aggregates", aggregates.drop(columns="cell")), ("poi", poi)):
        write_csv_atomic(df, out / f"{name}.csv")
    write_text_atomic(out / "results.md", "# Study results\n\n" + results_markdown(study, table, aggregates, poi))
    eval_mt = study.eval[(study.eval["setting"] == MULTITASK) & (study.eval["kind"] == UNIZERO)]
    if not eval_mt.empty:
        scaling_csv, figures["scaling"] = plot_scaling_with_reference(eval_mt, final, score, reps, seed)
        write_csv_atomic(scaling_csv, out / "scaling.csv")
    if not poi.empty:
        figures["poi"] = plot_poi(poi)
    latents = study_latents(study, out) if with_tsne and not eval_mt.empty else None
    if latents is not None:
        coords = tsne.embed(latents, seed=seed)
        figures["tsne"] = tsne.plot(coords, title=f"Multitask latents, {len(coords) // len(latents)} per game")
        write_csv_atomic(coords, out / "tsne.csv")
    for stem, fig in figures.items():
        save_figure(fig, out / stem, formats=FORMATS)
    return figures


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    parser.add_argument("paths", nargs="+", help="sweep folders, run folders, or copies of their small files")
    parser.add_argument("--out", required=True, help="folder for the figures and tables")
    parser.add_argument("--reps", type=int, default=2000, help="bootstrap resamples (%(default)s)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    try:
        figures = write_study(args.paths, args.out, reps=args.reps, seed=args.seed)
    except (RunLoadError, ValueError) as err:
        parser.exit(2, f"{parser.prog}: error: {' '.join(str(err).split())}\n")
    print(f"wrote {', '.join(f'{s}.png' for s in figures)} and results.md to {args.out}")
    if "tsne" not in figures:
        print(f"no t-SNE: no multitask run with a checkpoint and no {Path(args.out) / LATENTS_FILE}")


if __name__ == "__main__":
    main()
