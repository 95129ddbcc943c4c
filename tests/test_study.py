"""The study tooling: grid and single-task sweeps, the study launcher, its statistics and its figures."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from conftest import STUDY_SMOKE_ARGS, STUDY_TINY
from test_analysis import write_run

from analysis import scores, study, tsne
from analysis.stats import probability_of_improvement, probability_of_improvement_ci
from launch import study as launch_study
from launch import sweep
from unizero_mt.hydra_app import compose
from unizero_mt.tasks.normalization import RANDOM
from unizero_mt.tasks.registry import GAMES

FIGURES = ("curves", "curves_per_game", "groups_per_game", "scaling", "poi", "tsne")
ENV = {**os.environ, "OMP_NUM_THREADS": "1", "WANDB_MODE": "disabled"}


def manifest_jobs(sweep_dir: Path) -> dict[str, dict]:
    return {j["name"]: j for j in json.loads((sweep_dir / "manifest.json").read_text())["jobs"]}


# --- statistics, on cases computed by hand ---------------------------------------------------------------

@pytest.mark.parametrize("x, y, expected", [
    ({"A": [1, 2]}, {"A": [0, 3]}, 0.5),  # 1>0, 1<3, 2>0, 2<3
    ({"A": [1, 1]}, {"A": [1, 0]}, 0.75),  # ties count 1/2: (0.5 + 1 + 0.5 + 1) / 4
    ({"A": [2], "B": [0], "C": [3, 3]}, {"A": [1], "B": [1], "C": [3]}, 0.5),  # (1 + 0 + 0.5) / 3
    ({"A": [5, 6]}, {"A": [1, 2, 3]}, 1.0),
])
def test_probability_of_improvement_by_hand(x, y, expected):
    assert probability_of_improvement(x, y) == pytest.approx(expected)
    assert probability_of_improvement(y, x) == pytest.approx(1 - expected)


def test_probability_of_improvement_ci_by_hand():
    # x = [0, 1] resampled: P = 0 w.p. 1/4 ({0,0}), 1/2 w.p. 1/2, 1 w.p. 1/4 ({1,1}); y = [0.5] stays.
    est = probability_of_improvement_ci({"A": [0, 1]}, {"A": [0.5]}, reps=4000)
    assert (est.value, est.low, est.high) == (0.5, 0.0, 1.0)
    middle = probability_of_improvement_ci({"A": [0, 1]}, {"A": [0.5]}, reps=4000, confidence=0.4)
    assert (middle.low, middle.high) == (0.5, 0.5)  # the 30th and 70th percentiles both fall on 1/2
    sure = probability_of_improvement_ci({"A": [2, 3], "B": [9]}, {"A": [1, 1], "B": [8, 0]})
    assert (sure.value, sure.low, sure.high) == (1.0, 1.0, 1.0)
    with pytest.raises(ValueError, match="same tasks"):
        probability_of_improvement({"A": [1]}, {"B": [1]})


def test_stratified_bootstrap_resamples_within_each_task():
    # A's mean resampled from [0, 1] is 0, 1/2, 1 w.p. 1/4, 1/2, 1/4; B is always 2, so the mean over
    # tasks is 1, 1.25, 1.5. Resampling runs across tasks instead would reach below 1 (all of A's 0s).
    est = scores.bootstrap_ci({"A": [0.0, 1.0], "B": [2.0, 2.0]}, "mean", reps=4000)
    assert (est.value, est.low, est.high) == (1.25, 1.0, 1.5)
    middle = scores.bootstrap_ci({"A": [0.0, 1.0], "B": [2.0, 2.0]}, "mean", reps=4000, confidence=0.4)
    assert (middle.low, middle.high) == (1.25, 1.25)


# --- launching ---------------------------------------------------------------------------------------------

def test_grid_sweep_is_a_cartesian_product_with_named_runs(tmp_path, capsys):
    argv = ["--suite", "minatar2", "--nlayers", "1", "2", "--seeds", "0", "1", "--grid", "train.lr=1e-4,3e-4",
            "model.latent_norm=simnorm,softmax", "--backend", "local", "--sweep-dir", str(tmp_path / "s"),
            "--dry-run", "--", "+experiment=smoke"]
    assert sweep.main(argv) == 0
    jobs = manifest_jobs(tmp_path / "s")
    assert len(jobs) == 2 * 2 * 2 * 2
    job = jobs["nl2_lr-0.0003_latent_norm-softmax_s1"]
    assert job["overrides"] == ["tasks=minatar2", "+experiment=smoke", "train.lr=0.0003", "model.latent_norm=softmax",
                                "model.nlayer=2", "train.seed=1"]
    assert job["grid"] == {"train.lr": "0.0003", "model.latent_norm": "softmax"} and job["mode"] == "multitask"
    assert job["group"] == "nl2_lr-0.0003_latent_norm-softmax"
    for bad, message in ((["--grid", "model.nlayer=1,2"], "use --nlayers"), (["--grid", "train.lr=1,1"], "distinct"),
                         (["--grid", "train.lr=1,2", "--", "train.lr=3"], "set twice")):
        argv = ["--backend", "local", "--sweep-dir", str(tmp_path / "bad"), "--dry-run", *bad]
        assert sweep.main(argv) == 2 and message in capsys.readouterr().err
    assert not (tmp_path / "bad").exists()


def test_single_task_sweep_runs_each_game_alone_with_the_paper_settings(tmp_path):
    argv = ["--suite", "minatar3", "--nlayers", "2", "--single-task", "--backend", "local",
            "--sweep-dir", str(tmp_path / "s"), "--dry-run"]
    assert sweep.main(argv) == 0
    jobs = manifest_jobs(tmp_path / "s")
    assert sorted(jobs) == ["st_MinAtarBreakout_nl2_s0", "st_MinAtarSeaquest_nl2_s0", "st_MinAtarSpaceInvaders_nl2_s0"]
    job = jobs["st_MinAtarBreakout_nl2_s0"]
    assert (job["mode"], job["game"], job["group"]) == ("single-task", "MinAtarBreakout", "st_nl2")
    cfg = compose(job["overrides"])
    assert cfg.tasks.games == ["MinAtarBreakout"] and cfg.tasks.full_action_space is False
    assert cfg.train.task_batch_size == sweep.SINGLE_TASK_BATCH and cfg.model.nhead == 8  # model=single
    assert set(sweep.single_task_files("minatar")) == {game for game in GAMES if game.startswith("MinAtar")}


def test_single_task_sweep_on_dmc_runs_each_task_alone_with_the_paper_budget(tmp_path):
    argv = ["--suite", "dmc18", "--nlayers", "2", "--single-task", "--backend", "local",
            "--sweep-dir", str(tmp_path / "s"), "--dry-run"]
    assert sweep.main(argv) == 0
    jobs = manifest_jobs(tmp_path / "s")
    assert len(jobs) == 18 and "st_cartpole_swingup_nl2_s0" in jobs
    cfg = compose(jobs["st_cartpole_swingup_nl2_s0"]["overrides"])
    assert cfg.tasks.games == ["cartpole_swingup"] and cfg.train.task_batch_size == sweep.SINGLE_TASK_BATCH
    assert cfg.train.env_steps == 500_000  # conf/protocol/dmc.yaml, pulled in by every DMC task file
    assert compose(["tasks=dmc18"]).train.env_steps == 500_000
    assert compose(["tasks=dmc18", "train.env_steps=7"]).train.env_steps == 7
    assert compose(["tasks=atari8"]).train.env_steps == 400_000


def test_single_task_needs_a_task_file_per_game(tmp_path, monkeypatch):
    import unizero_mt.hydra_app

    (tmp_path / "tasks").mkdir()
    (tmp_path / "tasks" / "two.yaml").write_text("name: two\ngames: [Pong, Boxing]\nfull_action_space: true\n")
    (tmp_path / "tasks" / "pong.yaml").write_text("name: Pong\ngames: [Pong]\nfull_action_space: false\n")
    monkeypatch.setattr(unizero_mt.hydra_app, "CONFIG_DIR", str(tmp_path))
    assert sweep.single_task_files("pong") == {"Pong": "pong"}
    with pytest.raises(sweep.LaunchError, match="trains Boxing alone"):
        sweep.single_task_files("two")


def test_a_local_job_whose_process_is_gone_is_resubmitted(tmp_path):
    args, _ = sweep.parse_args(["--backend", "local", "--sweep-dir", str(tmp_path)])
    entry = sweep.JobEntry(name="nl1_s0", nlayer=1, seed=0, run_dir=str(tmp_path / "run"), overrides=[],
                           backend="local", state="running", job_id="999999999")
    (tmp_path / "run").mkdir()
    assert sweep.to_submit(entry, args)  # never started and its controller is gone
    job = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)", "submitit"])  # a live job
    cmdline = Path(f"/proc/{job.pid}/cmdline")
    while cmdline.exists() and b"submitit" not in cmdline.read_bytes():  # until it has exec'd
        time.sleep(0.01)
    try:
        launch = {"state": "running", "pid": job.pid, "updated": "now"}
        (tmp_path / "run" / "launch.json").write_text(json.dumps(launch))
        assert not sweep.to_submit(entry, args)
        (tmp_path / "run" / "launch.json").write_text(json.dumps({**launch, "pid": os.getpid()}))
        assert sweep.to_submit(entry, args)  # a live process, but not a job: its pid was reused
    finally:
        job.kill()
        job.wait()
    (tmp_path / "run" / "launch.json").write_text(json.dumps(launch))
    assert sweep.to_submit(entry, args)  # the job died with the launcher


# --- analysis on synthetic runs ----------------------------------------------------------------------------

def synthetic_study(root: Path) -> Path:
    """Multitask nlayer 4 and 8 on Pong + Boxing, each game alone at nlayer 4; two seeds each.

    ``write_run`` scores grow with nlayer, so the multitask nlayer 8 runs beat the single-task nlayer 4 runs.
    """
    for seed in (0, 1):
        for nlayer in (4, 8):
            write_run(root / f"nl{nlayer}_s{seed}", f"nl{nlayer}_s{seed}", nlayer, seed, games=["Pong", "Boxing"])
        for game in ("Pong", "Boxing"):
            write_run(root / f"st_{game}_nl4_s{seed}", f"st_{game}_nl4_s{seed}", 4, seed, games=[game])
    return root


def test_study_groups_settings_from_the_run_folders_alone(tmp_path):
    loaded = study.load_study(synthetic_study(tmp_path / "s"))
    groups = dict(zip(loaded.runs["run"], loaded.runs["group"]))
    assert groups["nl8_s1"] == "multitask nlayer=8" and groups["st_Pong_nl4_s0"] == "single-task nlayer=4"
    assert loaded.score == "normalized_score"  # Atari games have a human reference
    final = study.final_scores(loaded)
    poi = study.poi_table(final, loaded.score, reps=200).set_index(["x", "y"])
    assert poi.loc[("multitask nlayer=8", "single-task nlayer=4"), "value"] == 1.0 and poi["n_tasks"].eq(2).all()
    assert list(poi.index)[-1] == ("multitask nlayer=8", "multitask nlayer=4")  # depth: deeper over shallower
    table = study.per_game_table(final, loaded.score, reps=200).set_index(["group", "task"])
    pong = final[(final.group == "single-task nlayer=4") & (final.task == "Pong")]["return"]
    assert table.loc[("single-task nlayer=4", "Pong"), "return"] == pytest.approx(pong.mean())
    assert table.loc[("single-task nlayer=4", "Pong"), "n_runs"] == 2


def test_study_group_names_a_key_that_varies_within_a_setting(tmp_path):
    root = synthetic_study(tmp_path / "s")
    for config in root.glob("*/config.yaml"):
        sims = 8 if config.parent.name == "nl8_s0" else 16
        config.write_text(config.read_text() + f"search:\n  num_simulations: {sims}\n")
    runs = study.load_study(root).runs
    groups = dict(zip(runs["run"], runs["group"]))
    assert groups["nl8_s0"] == "multitask nlayer=8 num_simulations=8"
    assert groups["nl8_s1"] == "multitask nlayer=8 num_simulations=16"
    assert groups["st_Pong_nl4_s0"] == "single-task nlayer=4"


def three_group_final(scores: dict[tuple[str, str, str], list[float]]) -> pd.DataFrame:
    """Final-score rows from {(kind, setting, game): one score per seed}, grouped as ``load_study`` names them."""
    rows = []
    for (kind, setting, game), values in scores.items():
        group = f"{setting} nlayer=2" if kind == study.UNIZERO else f"{kind} {setting}"
        rows += [{"run": f"{group}/{game}/{seed}", "task": game, "kind": kind, "setting": setting, "group": group,
                  "seed": seed, "score": v} for seed, v in enumerate(values)]
    return pd.DataFrame(rows)


def test_three_group_design_compares_unizero_multitask_with_single_task_and_with_muzero_by_hand():
    mt, st, mz = (study.UNIZERO, study.MULTITASK), (study.UNIZERO, study.SINGLE_TASK), ("muzero", study.MULTITASK)
    final = three_group_final({
        (*mt, "A"): [3, 5, 7], (*mt, "B"): [1, 2, 3],
        (*st, "A"): [4, 6, 8], (*st, "B"): [0, 0, 0],  # A: 3 of 9 pairs won (5>4, 7>4, 7>6) -> 1/3; B: 1
        (*mz, "A"): [3, 3, 3], (*mz, "B"): [2, 2, 2],  # A: ties 1/2 x 1, wins 2 -> (0.5 + 1 + 1) / 3; B: (0 + .5 + 1)/3
    })
    assert study.comparison_pairs(final) == [("multitask nlayer=2", "muzero multitask"),
                                             ("multitask nlayer=2", "single-task nlayer=2")]
    poi = study.poi_table(final, "score", reps=500).set_index("y")
    assert poi.loc["single-task nlayer=2", "value"] == pytest.approx((1 / 3 + 1) / 2)
    assert poi.loc["muzero multitask", "value"] == pytest.approx((2.5 / 3 + 1.5 / 3) / 2)
    for y in poi.index:
        assert poi.loc[y, "low"] <= poi.loc[y, "value"] <= poi.loc[y, "high"] and poi.loc[y, "n_tasks"] == 2


def test_depth_pairs_compare_deeper_with_shallower_multitask_groups_that_differ_in_nlayer_alone():
    rows = [{"task": "A", "kind": study.UNIZERO, "setting": study.MULTITASK, "group": group, "seed": seed,
             "score": float(seed)} for group in ("multitask nlayer=1", "multitask nlayer=4", "multitask nlayer=2",
                                                 "multitask nlayer=2 lr=0.1") for seed in (0, 1)]
    pairs = study.comparison_pairs(pd.DataFrame(rows))
    assert pairs == [("multitask nlayer=2", "multitask nlayer=1"), ("multitask nlayer=4", "multitask nlayer=1"),
                     ("multitask nlayer=4", "multitask nlayer=2")]


def test_muzero_runs_group_by_kind_and_are_not_the_scaling_or_tsne_model(tmp_path):
    root = synthetic_study(tmp_path / "s")
    for seed in (0, 1):
        run = write_run(root / f"mz_s{seed}", f"mz_s{seed}", 4, seed, games=["Pong", "Boxing"])
        config = run / "config.yaml"
        config.write_text(config.read_text().replace("model:\n", "model:\n  kind: muzero\n"))
    loaded = study.load_study(root)
    groups = dict(zip(loaded.runs["run"], loaded.runs["group"]))
    assert groups["mz_s0"] == groups["mz_s1"] == "muzero multitask" and groups["nl4_s0"] == "multitask nlayer=4"
    pairs = study.comparison_pairs(study.final_scores(loaded))
    assert ("multitask nlayer=8", "muzero multitask") in pairs and ("muzero multitask", "single-task nlayer=4") \
        not in pairs and len(pairs) == 5 and pairs[-1] == ("multitask nlayer=8", "multitask nlayer=4")
    table = study.per_game_table(study.final_scores(loaded), loaded.score, reps=100)
    assert len(study.plot_groups_per_game(table, loaded.score).axes) == 2  # one panel per game


def test_minatar_scores_are_random_normalized(tmp_path):
    root = tmp_path / "s"
    for seed in (0, 1):
        write_run(root / f"m{seed}", f"m{seed}", 4, seed, games=["MinAtarBreakout", "MinAtarSeaquest"])
    loaded = study.load_study(root)
    assert loaded.score == RANDOM.column
    row = loaded.eval.iloc[0]
    random = GAMES[row.task].random_score
    assert row[RANDOM.column] == pytest.approx((row["return"] - random) / random)



def test_dmc_scores_are_return_over_1000(tmp_path):
    root = tmp_path / "s"
    for seed in (0, 1):
        write_run(root / f"d{seed}", f"d{seed}", 4, seed, games=["cartpole_swingup", "reacher_easy"])
    loaded = study.load_study(root)
    assert loaded.score == "max_normalized"
    assert loaded.eval["max_normalized"].to_numpy() == pytest.approx(loaded.eval["return"].to_numpy() / 1000)

# --- the study end to end on a real smoke sweep ------------------------------------------------------------

def test_study_smoke_runs_then_analyze_builds_every_figure_and_rebuilds_from_the_copies(study_smoke, tmp_path):
    jobs = manifest_jobs(study_smoke)
    assert sorted(jobs) == ["nl1_kind-muzero_recipe-small-budget_s0", "nl1_kind-muzero_recipe-small-budget_s1",
                            "nl1_s0", "nl1_s1",
                            "st_MinAtarBreakout_nl1_s0", "st_MinAtarBreakout_nl1_s1",
                            "st_MinAtarSpaceInvaders_nl1_s0", "st_MinAtarSpaceInvaders_nl1_s1"]
    assert {j["state"] for j in jobs.values()} == {"done"}
    out = tmp_path / "docs"
    assert launch_study.main(["analyze", "--sweep-dir", str(study_smoke), "--out", str(out), "--reps", "200"]) == 0
    for stem in FIGURES:
        assert (out / f"{stem}.png").stat().st_size > 0, stem
    copied = {p.relative_to(out / "runs").as_posix() for p in (out / "runs").rglob("*") if p.is_file()}
    assert copied == {f"{run}/{f}" for run in jobs for f in ("run.json", "config.yaml", "metrics/eval.csv",
                                                             "metrics/train.csv", "metrics/health.csv",
                                                             "console.log")}  # no checkpoints
    assert all("[train] env_steps" in (out / "runs" / run / "console.log").read_text() for run in jobs)
    latents = tsne.load_latents(out / "latents.npz")
    assert {g: z.shape[0] for g, z in latents.items()} == {"MinAtarBreakout": 40, "MinAtarSpaceInvaders": 40}
    table = pd.read_csv(out / "final_per_game.csv")
    assert set(table["group"]) == {"multitask nlayer=1", "muzero multitask", "single-task nlayer=1"}
    assert table["n_runs"].eq(2).all()
    poi = pd.read_csv(out / "poi.csv")
    assert {(x, y) for x, y in zip(poi["x"], poi["y"])} == {("multitask nlayer=1", "muzero multitask"),
                                                          ("multitask nlayer=1", "single-task nlayer=1")}
    assert "random-normalized" in (out / "results.md").read_text()

    rebuilt = tmp_path / "clone"  # a fresh clone has the copies and the latents file, no checkpoints
    (rebuilt / "docs").mkdir(parents=True)
    (rebuilt / "docs" / "latents.npz").write_bytes((out / "latents.npz").read_bytes())
    done = subprocess.run([sys.executable, "-m", "analysis.study", str(out / "runs"), "--out", str(rebuilt / "docs"),
                           "--reps", "200"], capture_output=True, text=True, timeout=300, env=ENV)
    assert done.returncode == 0, done.stderr[-3000:]
    for stem in FIGURES:
        assert (rebuilt / "docs" / f"{stem}.png").is_file(), stem
    for name in ("final_per_game.csv", "poi.csv", "scaling.csv", "tsne.csv"):
        pd.testing.assert_frame_equal(pd.read_csv(out / name), pd.read_csv(rebuilt / "docs" / name))


def test_rerunning_the_study_skips_finished_runs(study_smoke):
    again = subprocess.run([sys.executable, "-m", "launch.study", "run", "--sweep-dir", str(study_smoke),
                            *STUDY_SMOKE_ARGS, "--", *STUDY_TINY], capture_output=True, text=True, timeout=300, env=ENV)
    assert again.returncode == 0, again.stderr[-3000:]
    assert again.stdout.count("already done, skipped") == 8


@pytest.mark.slow
def test_killed_study_resumes_when_the_command_is_rerun(tmp_path):
    """Kill the launcher and its jobs mid-run (SIGKILL to the process group), rerun: the run resumes."""
    sweep_dir = tmp_path / "s"
    long = [*STUDY_TINY, "train.env_steps=400", "train.checkpoint_interval=40", "eval.interval=1000"]
    cmd = [sys.executable, "-m", "launch.study", "run", "--sweep-dir", str(sweep_dir), "--suite", "minatar2",
           "--multitask-nlayers", "1", "--single-task-nlayer", "1", "--seeds", "0", "1", "--max-parallel", "1",
           "--", *long]
    proc = subprocess.Popen(cmd, env=ENV, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    first = sweep_dir / "runs" / "nl1_s0"
    deadline = time.time() + 300
    while not list((first / "checkpoints").glob("step_*")) and time.time() < deadline:
        time.sleep(0.2)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    assert json.loads((first / "launch.json").read_text())["state"] == "running"  # stale: nobody ran it down
    done = subprocess.run(cmd, env=ENV, capture_output=True, text=True, timeout=1800)
    assert done.returncode == 0, done.stderr[-3000:]
    assert "is gone; resubmitting" in done.stdout
    log = Path(manifest_jobs(sweep_dir)["nl1_s0"]["log"]).read_text()
    assert "[resume] step_" in log
    assert np.all([json.loads((p / "run.json").read_text())["status"] == "done"
                   for p in (sweep_dir / "runs").iterdir()])
