"""Analysis: loaders on synthetic run folders, normalized scores, curves, scaling, t-SNE."""
from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import types
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml
from sklearn.metrics import silhouette_score

from analysis import curves, runs, scaling, scores, tsne
from unizero_mt import run_files
from unizero_mt.tasks.registry import GAMES, SUITES, human_normalized_score

GAMES8 = SUITES["atari8"]
NLAYERS = (4, 8, 12)
PARAMS = {4: 31_000_000, 8: 59_000_000, 12: 87_000_000}
SKILL = {4: 0.2, 8: 0.4, 12: 0.6}  # synthetic final normalized score per model size
STEPS = list(range(0, 100_001, 10_000))


def write_run(run_dir: Path, name: str, nlayer: int, seed: int, games: list[str] = GAMES8,
              steps: list[int] = STEPS, step_offset: int = 0) -> Path:
    """A run folder in the trainer's format, with scores that grow with steps and nlayer."""
    rng = np.random.default_rng(1000 * nlayer + seed)
    (run_dir / "metrics").mkdir(parents=True)
    (run_dir / "checkpoints").mkdir()
    (run_dir / "checkpoints" / "last.pt").write_bytes(b"")
    config = {"tasks": {"name": "atari8", "games": games}, "model": {"nlayer": nlayer},
              "train": {"seed": seed}}
    (run_dir / "config.yaml").write_text(yaml.safe_dump(config))
    eval_rows, train_rows = [], []
    for i, step in enumerate(steps):
        for game in games:
            info = GAMES[game]
            top = info.human_score if info.human_score is not None else info.random_score + 10
            frac = SKILL[nlayer] * step / steps[-1] + rng.normal(0, 0.02)
            ret = info.random_score + frac * (top - info.random_score)
            eval_rows.append({"env_steps": step + step_offset, "task": game, "return_mean": ret,
                              "return_std": 1.0, "episodes": 4,
                              "normalized_score": human_normalized_score(game, ret),
                              "updates": i * 100, "wall_time_s": 10.0 * i})
        for task in [*games, "all"]:
            train_rows.append({"update": i * 100, "env_steps": step, "task": task,
                               "loss_total": 1.0 / (i + 1), "loss_latent": 0.1, "loss_reward": 0.1,
                               "loss_policy": 0.5, "loss_value": 0.3, "policy_entropy": 2.0,
                               "grad_norm": 1.5, "skipped_updates": 0})
    pd.DataFrame(eval_rows).to_csv(run_dir / "metrics" / "eval.csv", index=False)
    pd.DataFrame(train_rows).to_csv(run_dir / "metrics" / "train.csv", index=False)
    last = [r["normalized_score"] for r in eval_rows[-len(games):]]
    run_info = {"name": name, "code_version": "abc123", "params": PARAMS[nlayer],
                "nlayer": nlayer, "seed": seed, "suite": "atari8", "games": games,
                "status": "done", "env_steps": {g: steps[-1] for g in games},
                "updates": (len(steps) - 1) * 100, "wall_time_s": 100.0,
                "last_normalized_mean": float(np.mean(last)),
                "started": "2025-01-01T00:00:00", "updated": "2025-01-01T01:00:00"}
    (run_dir / "run.json").write_text(json.dumps(run_info))
    return run_dir


def write_sweep(root: Path, seeds: tuple[int, ...] = (0, 1)) -> Path:
    """A sweep folder: manifest.json and one run per (nlayer, seed), nested two levels deep."""
    root.mkdir(parents=True, exist_ok=True)
    names = []
    for nlayer in NLAYERS:
        for seed in seeds:
            name = f"atari8-nlayer{nlayer}-seed{seed}"
            write_run(root / f"nlayer{nlayer}" / f"seed{seed}", name, nlayer, seed)
            names.append(name)
    (root / "manifest.json").write_text(json.dumps({"name": "synthetic", "runs": names}))
    return root


@pytest.fixture(scope="module")
def sweep(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_sweep(tmp_path_factory.mktemp("sweep"))


@pytest.fixture(scope="module")
def loaded(sweep: Path) -> runs.Runs:
    return runs.load_runs(sweep)


# --- scores ---------------------------------------------------------------------------

def test_paper_table_matches_registry() -> None:
    table = pd.read_csv(scores.PAPER_TABLE)
    assert sorted(table["game"]) == sorted(SUITES["atari26"])
    for game, rnd, human in zip(table["game"], table["random"], table["human"]):
        assert (GAMES[game].random_score, GAMES[game].human_score) == (rnd, human)


@pytest.mark.parametrize("column, mean, median", [
    ("unizero", 0.39, 0.22), ("muzero_reproduced", 0.44, 0.13), ("muzero", 0.56, 0.23)])
def test_paper_aggregates_reproduced(column: str, mean: float, median: float) -> None:
    table = pd.read_csv(scores.PAPER_TABLE)
    normalized = scores.normalize_table(table, [column])
    per_task = {g: [s] for g, s in zip(normalized["game"], normalized[column])}
    assert round(scores.aggregate(per_task, "mean"), 2) == mean
    assert round(scores.aggregate(per_task, "median"), 2) == median


def test_aggregates_follow_their_definitions() -> None:
    per_task = {"a": [0.0, 1.0], "b": [2.0, 4.0], "c": [10.0, 20.0], "d": [-1.0, 1.0]}
    assert scores.aggregate(per_task, "mean") == pytest.approx(np.mean([0.5, 3.0, 15.0, 0.0]))
    assert scores.aggregate(per_task, "median") == pytest.approx(np.median([0.5, 3.0, 15.0, 0.0]))
    flat = np.sort(np.concatenate(list(per_task.values())))
    assert scores.aggregate(per_task, "iqm") == pytest.approx(flat[2:6].mean())
    with pytest.raises(ValueError, match="unknown metric"):
        scores.aggregate(per_task, "max")


def _sample_runs(n_runs: int, n_tasks: int = 10, seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    return {f"t{t}": rng.normal(0.1 * t, 0.3, size=n_runs) for t in range(n_tasks)}


@pytest.mark.parametrize("metric", scores.METRICS)
def test_bootstrap_ci_contains_point_and_shrinks(metric: str) -> None:
    few = scores.bootstrap_ci(_sample_runs(3), metric, reps=2000)
    many = scores.bootstrap_ci(_sample_runs(40), metric, reps=2000)
    for est in (few, many):
        assert est.low <= est.value <= est.high
    assert many.high - many.low < 0.6 * (few.high - few.low)


def test_bootstrap_is_seeded() -> None:
    data = _sample_runs(5)
    assert scores.bootstrap_ci(data, "iqm", seed=3) == scores.bootstrap_ci(data, "iqm", seed=3)
    assert scores.bootstrap_ci(data, "iqm", seed=3) != scores.bootstrap_ci(data, "iqm", seed=4)


def test_scores_cli_prints_paper_aggregates() -> None:
    out = subprocess.run([sys.executable, "-m", "analysis.scores", str(scores.PAPER_TABLE)],
                         capture_output=True, text=True, check=True).stdout
    assert "Alien" in out and "UpNDown" in out
    lines = {line.split()[0]: line.split()[1:] for line in out.splitlines() if line.strip()}
    # columns: muzero, muzero_reproduced, unizero; the paper rounds to 2 decimals
    assert [float(v) for v in lines["mean"]] == pytest.approx([0.56, 0.44, 0.39], abs=0.0055)
    assert [float(v) for v in lines["median"]] == pytest.approx([0.23, 0.13, 0.22], abs=0.0055)
    assert "iqm" in lines


def test_scores_cli_repeated_games_give_cis(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    rows = [{"game": g, "mine": GAMES[g].human_score * f, "other": 1.0}
            for g in GAMES8 for f in (0.3, 0.5, 0.7)]
    path = tmp_path / "mine.csv"
    pd.DataFrame(rows).to_csv(path, index=False)
    scores.main([str(path), "--score-column", "mine"])
    out = capsys.readouterr().out
    assert "95% stratified-bootstrap CI" in out and "other" not in out
    assert "[" in out.split("aggregate")[1]


def test_scores_cli_names_bad_input(tmp_path: Path) -> None:
    path = tmp_path / "bad.csv"
    pd.DataFrame({"game": ["Alien", "NotAGame"], "score": [1.0, 2.0]}).to_csv(path, index=False)
    with pytest.raises(SystemExit):
        scores.main([str(path)])
    with pytest.raises(ValueError, match="NotAGame"):
        scores.summarize_csv(path)
    with pytest.raises(ValueError, match="nope"):
        scores.summarize_csv(scores.PAPER_TABLE, ["nope"])


# --- loaders --------------------------------------------------------------------------

def test_load_sweep_gives_tidy_frames(loaded: runs.Runs) -> None:
    assert len(loaded.runs) == len(NLAYERS) * 2
    assert set(loaded.runs["status"]) == {"done"}
    ev = loaded.eval
    for col in ["run", "nlayer", "params", "seed", "suite", "task", "env_steps", "return",
                "normalized_score"]:
        assert col in ev.columns
    assert len(ev) == len(loaded.runs) * len(GAMES8) * len(STEPS)
    assert set(ev["task"]) == set(GAMES8)
    assert dict(zip(ev["nlayer"], ev["params"])) == PARAMS
    assert list(loaded.manifests.values())[0]["name"] == "synthetic"


def test_load_one_run_and_a_list(sweep: Path) -> None:
    one = runs.load_runs(sweep / "nlayer4" / "seed0")
    assert list(one.runs["run"]) == ["atari8-nlayer4-seed0"]
    two = runs.load_runs([sweep / "nlayer4", sweep / "nlayer8" / "seed1"])
    assert sorted(two.runs["run"]) == ["atari8-nlayer4-seed0", "atari8-nlayer4-seed1",
                                       "atari8-nlayer8-seed1"]
    train = runs.load_train(sweep / "nlayer4" / "seed0")
    assert {"all", *GAMES8} == set(train["task"]) and (train["nlayer"] == 4).all()


def test_loaders_use_the_trainer_columns(tmp_path: Path) -> None:
    assert runs.EVAL_COLUMNS is run_files.EVAL_COLUMNS and runs.TRAIN_COLUMNS is run_files.TRAIN_COLUMNS
    run_dir = write_run(tmp_path / "r", "r", 4, 0)
    assert {"grad_norm", "skipped_updates"} <= set(runs.load_train(run_dir).columns)
    path = run_dir / "metrics" / "train.csv"
    pd.read_csv(path).drop(columns="grad_norm").to_csv(path, index=False)
    with pytest.raises(runs.RunLoadError, match=r"train.csv: missing column\(s\) grad_norm"):
        runs.load_train(run_dir)


def test_two_sweeps_with_the_same_run_names(tmp_path: Path) -> None:
    a, b = write_sweep(tmp_path / "sweepA", seeds=(0,)), write_sweep(tmp_path / "sweepB", seeds=(0,))
    names = [f"atari8-nlayer{n}-seed0" for n in NLAYERS]
    assert list(runs.load_runs(a).runs["run"]) == names  # one sweep keeps its names
    both = runs.load_runs([a, b])
    ids = [f"{s}/nlayer{n}/seed0" for n in NLAYERS for s in ("sweepA", "sweepB")]
    assert list(both.runs["run"]) == ids
    assert sorted(both.eval["run"].unique()) == sorted(ids) and len(both.manifests) == 2
    out = tmp_path / "out"
    curves.main([str(a), str(b), "--out", str(out), "--group", "suite", "--reps", "20"])
    assert (pd.read_csv(out / "curves_per_game.csv")["n_runs"] == 2 * len(NLAYERS)).all()


@pytest.mark.parametrize("cli", ["runs", "curves", "scaling"])
def test_analysis_clis_exit_2_naming_the_bad_file(tmp_path: Path, capsys: pytest.CaptureFixture,
                                                  cli: str) -> None:
    bad = write_run(tmp_path / "bad", "bad", 4, 0)
    (bad / "config.yaml").write_text("tasks: [unclosed\nmodel: {")  # YAML errors span several lines
    main = {"runs": runs.main, "curves": curves.main, "scaling": scaling.main}[cli]
    extra = [] if cli == "runs" else ["--out", str(tmp_path / "out")]
    with pytest.raises(SystemExit) as exited:
        main([str(bad), *extra])
    assert exited.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and re.search(r"error: \S*bad[/\\]config.yaml: not valid YAML", err), err


def test_runs_cli_summarizes_and_exports(sweep: Path, tmp_path: Path,
                                         capsys: pytest.CaptureFixture) -> None:
    runs.main([str(sweep), "--eval-csv", str(tmp_path / "eval.csv")])
    out = capsys.readouterr().out
    assert out.count("atari8-nlayer") == len(NLAYERS) * 2
    assert len(pd.read_csv(tmp_path / "eval.csv")) == len(NLAYERS) * 2 * len(GAMES8) * len(STEPS)


def test_loader_falls_back_on_config_and_fills_scores(tmp_path: Path) -> None:
    run_dir = write_run(tmp_path / "r", "r", 8, 3)
    info = json.loads((run_dir / "run.json").read_text())
    del info["nlayer"], info["seed"], info["name"]
    (run_dir / "run.json").write_text(json.dumps(info))
    ev = pd.read_csv(run_dir / "metrics" / "eval.csv")
    ev["normalized_score"] = np.nan
    ev.to_csv(run_dir / "metrics" / "eval.csv", index=False)
    loaded = runs.load_runs(run_dir)
    assert loaded.runs.loc[0, ["run", "nlayer", "seed"]].tolist() == ["r", 8, 3]
    ev = loaded.eval
    expected = [human_normalized_score(t, r) for t, r in zip(ev["task"], ev["return"])]
    np.testing.assert_allclose(ev["normalized_score"], expected)  # filled in from the returns


def _broken(tmp_path: Path, tag: str) -> Path:
    return write_run(tmp_path / tag, tag, 4, 0)


def test_loader_errors_name_the_file(tmp_path: Path) -> None:
    bad_json = _broken(tmp_path, "json")
    (bad_json / "run.json").write_text("{not json")
    with pytest.raises(runs.RunLoadError, match=r"json[/\\]run.json: not valid JSON"):
        runs.load_runs(bad_json)

    no_params = _broken(tmp_path, "params")
    info = json.loads((no_params / "run.json").read_text())
    del info["params"]
    (no_params / "run.json").write_text(json.dumps(info))
    with pytest.raises(runs.RunLoadError, match=r"params[/\\]run.json: missing params"):
        runs.load_runs(no_params)

    bad_type = _broken(tmp_path, "type")
    info = json.loads((bad_type / "run.json").read_text())
    (bad_type / "run.json").write_text(json.dumps({**info, "nlayer": "twelve"}))
    with pytest.raises(runs.RunLoadError, match=r"type[/\\]run.json: .* must be integers"):
        runs.load_runs(bad_type)

    no_col = _broken(tmp_path, "col")
    pd.read_csv(no_col / "metrics" / "eval.csv").drop(columns="task").to_csv(
        no_col / "metrics" / "eval.csv", index=False)
    with pytest.raises(runs.RunLoadError, match=r"eval.csv: missing column\(s\) task"):
        runs.load_runs(no_col)

    no_eval = _broken(tmp_path, "noeval")
    (no_eval / "metrics" / "eval.csv").unlink()
    with pytest.raises(runs.RunLoadError, match=r"noeval[/\\]metrics[/\\]eval.csv: file is missing"):
        runs.load_runs(no_eval)

    with pytest.raises(runs.RunLoadError, match="appears twice"):
        runs.load_runs([_broken(tmp_path, "dup"), tmp_path / "dup"])
    (tmp_path / "empty").mkdir()
    with pytest.raises(runs.RunLoadError, match="no run.json"):
        runs.load_runs(tmp_path / "empty")


def test_running_run_without_evals_loads_empty(tmp_path: Path) -> None:
    run_dir = _broken(tmp_path, "live")
    info = json.loads((run_dir / "run.json").read_text())
    (run_dir / "run.json").write_text(json.dumps({**info, "status": "running"}))
    (run_dir / "metrics" / "eval.csv").unlink()
    with pytest.warns(UserWarning, match="no eval rows yet"):
        loaded = runs.load_runs(run_dir)
    assert loaded.eval.empty and len(loaded.runs) == 1


# --- curves and scaling ---------------------------------------------------------------

def test_interpolation_aligns_offset_steps(tmp_path: Path) -> None:
    write_run(tmp_path / "a", "a", 4, 0)
    write_run(tmp_path / "b", "b", 4, 1, step_offset=5_000)
    ev = runs.load_runs(tmp_path).eval
    grid = curves.interpolate(ev, [0, 50_000, 102_000])
    for run, missing in [("a", [False, False, True]), ("b", [True, False, False])]:
        at = grid[grid["run"] == run].groupby("env_steps")["normalized_score"]
        assert at.apply(lambda s: s.isna().all()).tolist() == missing
    agg = curves.aggregate_curves(ev, metrics=["mean"]).set_index("env_steps")["n_runs"]
    assert (agg[0], agg[5_000], agg[50_000], agg[105_000]) == (1, 2, 2, 1)


def test_per_game_curves_figure(loaded: runs.Runs, tmp_path: Path) -> None:
    data = curves.per_game_curves(loaded.eval, "nlayer", reps=200)
    assert (data["n_runs"] == 2).all() and (data["low"] <= data["value"] + 1e-12).all()
    fig = curves.plot_per_game(data, "nlayer")
    assert sorted(ax.get_title() for ax in fig.axes) == sorted(GAMES8)
    for ax in fig.axes:
        assert [line.get_label() for line in ax.get_lines()] == ["nlayer=4", "nlayer=8", "nlayer=12"]
    assert [t.get_text() for t in fig.legends[0].get_texts()] == ["nlayer=4", "nlayer=8", "nlayer=12"]


def test_aggregate_curves_order_model_sizes(loaded: runs.Runs) -> None:
    data = curves.aggregate_curves(loaded.eval, "nlayer", reps=200)
    final = data[data["env_steps"] == STEPS[-1]]
    for metric in scores.METRICS:
        values = final[final["metric"] == metric].sort_values("nlayer")["value"].to_numpy()
        np.testing.assert_allclose(values, [SKILL[n] for n in NLAYERS], atol=0.05)
    fig = curves.plot_aggregate(data, "nlayer")
    assert [ax.get_title() for ax in fig.axes] == ["Mean", "Median", "IQM"]
    assert all(len(ax.get_lines()) == len(NLAYERS) for ax in fig.axes)


def test_curves_cli_writes_figures(sweep: Path, tmp_path: Path) -> None:
    curves.main([str(sweep), "--out", str(tmp_path), "--group", "run", "--reps", "50"])
    for name in ["curves_per_game", "curves_aggregate"]:
        for ext in ("png", "pdf", "csv"):
            assert (tmp_path / f"{name}.{ext}").stat().st_size > 0
    per_game = pd.read_csv(tmp_path / "curves_per_game.csv")
    assert per_game["run"].nunique() == 6


def test_scaling_table_and_figure(loaded: runs.Runs, tmp_path: Path) -> None:
    table = scaling.scaling_table(loaded.eval, reps=500)
    assert len(table) == len(NLAYERS) * len(scores.METRICS)
    assert (table["n_runs"] == 2).all() and (table["n_tasks"] == len(GAMES8)).all()
    assert ((table["low"] <= table["value"]) & (table["value"] <= table["high"])).all()
    means = table[table["metric"] == "mean"].sort_values("nlayer")
    assert list(means["params"]) == [PARAMS[n] for n in NLAYERS]
    assert means["value"].is_monotonic_increasing
    fig = scaling.plot_scaling(table)
    assert [ax.get_xlabel() for ax in fig.axes] == list(scaling.X_LABELS.values())
    for ax in fig.axes:
        assert [line.get_label() for line in ax.get_lines()] == ["Mean", "Median", "IQM"]
        assert all(len(line.get_xdata()) == len(NLAYERS) for line in ax.get_lines())
    scaling.main([str(loaded.runs["path"][0]), "--out", str(tmp_path), "--reps", "50"])
    assert all((tmp_path / f"scaling.{ext}").stat().st_size > 0 for ext in ("png", "pdf", "csv"))


def test_scores_at_budget(loaded: runs.Runs) -> None:
    at_half = scaling.scores_at(loaded.eval, 50_000)
    assert len(at_half) == len(loaded.runs) * len(GAMES8)
    assert (at_half["env_steps"] == 50_000).all()
    final = scaling.scores_at(loaded.eval)
    assert (final["env_steps"] == STEPS[-1]).all()
    with pytest.warns(UserWarning, match="not evaluated up to"):
        assert scaling.scores_at(loaded.eval, 200_000).empty


def test_games_without_human_reference(tmp_path: Path) -> None:
    for n in (4, 8):
        write_run(tmp_path / "mixed" / str(n), f"mixed{n}", n, 0, games=["Pong", "MinAtarBreakout"])
        write_run(tmp_path / "minatar" / str(n), f"minatar{n}", n, 0, games=SUITES["minatar"])
    mixed = runs.load_runs(tmp_path / "mixed").eval
    assert scores.default_score(mixed) == "normalized_score"
    agg = curves.aggregate_curves(mixed, metrics=["mean"], reps=50)
    assert not agg.empty and agg["env_steps"].max() == STEPS[-1]
    assert (scaling.scaling_table(mixed, reps=50)["n_tasks"] == 1).all()

    minatar = runs.load_runs(tmp_path / "minatar").eval
    assert minatar["normalized_score"].isna().all()
    assert scores.default_score(minatar) == "return"
    with pytest.raises(ValueError, match="score='return'"):
        curves.per_game_curves(minatar)
    with pytest.raises(ValueError, match="score='return'"):
        scaling.scaling_table(minatar)
    out = tmp_path / "out"
    curves.main([str(tmp_path / "minatar"), "--out", str(out), "--reps", "50"])
    scaling.main([str(tmp_path / "minatar"), "--out", str(out), "--reps", "50"])
    assert set(pd.read_csv(out / "curves_per_game.csv")["task"]) == set(SUITES["minatar"])
    table = pd.read_csv(out / "scaling.csv")
    assert (table["score"] == "return").all() and (table["n_tasks"] == len(SUITES["minatar"])).all()


# --- t-SNE ----------------------------------------------------------------------------

def _clusters(n: int = tsne.TRANSITIONS_PER_GAME, dim: int = 64) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(0)
    return {g: rng.normal(8.0 * i, 1.0, size=(n, dim)) for i, g in enumerate(GAMES8)}


@pytest.fixture(scope="module")
def embedding() -> pd.DataFrame:
    return tsne.embed(_clusters(), seed=0, perplexity=30)


def test_tsne_one_point_per_transition(embedding: pd.DataFrame) -> None:
    assert len(embedding) == len(GAMES8) * 40
    assert embedding["game"].value_counts().to_dict() == {g: 40 for g in GAMES8}
    assert list(embedding.columns) == ["game", "x", "y"]
    assert silhouette_score(embedding[["x", "y"]], embedding["game"]) > 0.5


def test_tsne_plot_has_one_legend_entry_per_game(embedding: pd.DataFrame) -> None:
    fig = tsne.plot(embedding)
    ax = fig.axes[0]
    assert [t.get_text() for t in ax.get_legend().get_texts()] == GAMES8
    assert sum(len(c.get_offsets()) for c in ax.collections) == len(embedding)


def test_tsne_rejects_bad_input() -> None:
    with pytest.raises(ValueError, match="perplexity"):
        tsne.embed({"Pong": np.zeros((5, 3))}, perplexity=30)
    with pytest.raises(ValueError, match="one D"):
        tsne.embed({"Pong": np.zeros((5, 3)), "Boxing": np.zeros((5, 4))}, perplexity=2)


def test_tsne_cli_on_latents_file_and_run_dir(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    latents = {g: z[:, :16] for g, z in list(_clusters(n=12).items())[:3]}
    path = tsne.save_latents(latents, tmp_path / "latents.npz")
    tsne.main([str(path), "--out", str(tmp_path / "from_file"), "--perplexity", "5"])
    coords = pd.read_csv(tmp_path / "from_file" / "tsne.csv")
    assert coords["game"].value_counts().to_dict() == {g: 12 for g in latents}
    assert (tmp_path / "from_file" / "tsne.png").stat().st_size > 0

    calls = []

    def rollout_latents(run_dir: str, transitions_per_game: int = 40, seed: int = 0,
                        device: str = "cpu") -> dict[str, np.ndarray]:
        calls.append((run_dir, transitions_per_game, seed, device))
        return {g: z[:transitions_per_game] for g, z in latents.items()}

    monkeypatch.setitem(sys.modules, "unizero_mt.evaluate",
                        types.SimpleNamespace(rollout_latents=rollout_latents))
    run_dir = _broken(tmp_path, "trained")
    out = tmp_path / "from_run"
    tsne.main([str(run_dir), "--out", str(out), "--transitions", "10", "--perplexity", "5"])
    assert calls == [(str(run_dir), 10, 0, "cpu")]
    assert set(tsne.load_latents(out / "latents.npz")) == set(latents)
    assert len(pd.read_csv(out / "tsne.csv")) == 30
