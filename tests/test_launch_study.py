"""The MinAtar study's design: its runs, groups and overrides, MuZero's size match, and the projected wall time."""
import json
from pathlib import Path

import pytest
from conftest import STUDY_TINY

from launch import study as launch_study
from launch import study_plan
from launch.manifest import JobEntry, LaunchError
from unizero_mt.config import EnvConfig, MinAtarObs, ModelKind
from unizero_mt.hydra_app import compose

GAMES = ("MinAtarBreakout", "MinAtarSpaceInvaders", "MinAtarSeaquest")
D = 32  # STUDY_TINY's model.latent_dim


@pytest.fixture(scope="module")
def planned(tmp_path_factory: pytest.TempPathFactory) -> dict[str, dict]:
    """The default study, planned (`run --dry-run`): manifest jobs by name."""
    sweep_dir = tmp_path_factory.mktemp("study") / "s"
    assert launch_study.main(["run", "--sweep-dir", str(sweep_dir), "--dry-run"]) == 0
    manifest = json.loads((sweep_dir / "manifest.json").read_text())
    assert manifest["args"]["max_parallel"] == 2 and manifest["args"]["cpus_per_job"] == 1
    return {j["name"]: j for j in manifest["jobs"]}


def test_the_study_plans_21_runs_in_four_groups_of_three_seeds_longest_first(planned):
    groups = {"nl4": "multitask", "nl2": "multitask", "nl1": "multitask", "nl2_kind-muzero_recipe-small-budget": "multitask"}
    expected = [f"{g}_s{s}" for g in groups for s in (0, 1, 2)]
    expected += [f"st_{game}_nl2_s{s}" for game in GAMES for s in (0, 1, 2)]
    assert sorted(planned) == sorted(expected) and {j["state"] for j in planned.values()} == {"dry-run"}
    for name in expected[:12]:
        assert (planned[name]["group"], planned[name]["mode"]) == (name.rsplit("_s", 1)[0], "multitask")
    assert {planned[n]["group"] for n in expected[12:]} == {"st_nl2"}
    for name, job in planned.items():
        muzero = job["group"] == "nl2_kind-muzero_recipe-small-budget"
        assert ("model.kind=muzero" in job["overrides"]) == muzero, name
        assert (job["grid"] == {"model.kind": "muzero", "train.recipe": "small_budget"}) == muzero, name


def test_every_group_composes_with_the_same_env_steps_and_its_own_settings(planned):
    configs = {name: compose(job["overrides"]) for name, job in planned.items()}
    assert {c.train.env_steps for c in configs.values()} == {20_000}  # the same env steps per game everywhere
    assert {c.eval.interval for c in configs.values()} == {5_000}
    assert {c.train.checkpoint_interval for c in configs.values()} == {2_500}
    assert {c.env.minatar_obs for c in configs.values()} == {EnvConfig.minatar_obs}  # not forced by the preset
    for group, seeds in (("nl4", 3), ("nl2_kind-muzero_recipe-small-budget", 3), ("st_nl2", 9)):
        assert sum(j["group"] == group for j in planned.values()) == seeds
    unizero_mt, single = configs["nl2_s0"], configs["st_MinAtarSeaquest_nl2_s2"]
    muzero = configs["nl2_kind-muzero_recipe-small-budget_s1"]
    assert (muzero.model.kind, muzero.train.seed) == (ModelKind.muzero, 1)
    assert {c.model.kind for n, c in configs.items() if "muzero" not in n} == {ModelKind.unizero}
    # MuZero multitask keeps the multitask per-task batch, not its single-task 256; its small-budget recipe applies
    assert muzero.train.task_batch_size == unizero_mt.train.task_batch_size == 16
    assert (muzero.train.recipe, muzero.train.optimizer.value, muzero.train.lr) == ("small_budget", "adamw", 3e-4)
    assert (muzero.train.latent_coef, muzero.train.target.value, unizero_mt.train.latent_coef) == (2.0, "hard", 10.0)
    assert muzero.tasks.games == unizero_mt.tasks.games == list(GAMES) and unizero_mt.tasks.full_action_space
    # single-task: the game alone, its minimal action set, the paper's 64:32 batch ratio, nlayer 2
    assert single.tasks.games == ["MinAtarSeaquest"] and single.tasks.full_action_space is False
    assert (single.train.task_batch_size, single.model.nlayer) == (32, 2)
    assert single.model.latent_dim == unizero_mt.model.latent_dim == muzero.model.latent_dim == 128


def test_overrides_after_the_separator_reach_every_run_and_model_kind_is_refused(tmp_path):
    args, overrides = launch_study.parse_args(["run", "--sweep-dir", str(tmp_path), "--seeds", "0", "1",
                                               "--", "env.minatar_obs=frames"])
    _, entries = launch_study.study_entries(args, overrides, muzero_nlayer=2)
    assert len(entries) == 4 * 2 + 3 * 2
    assert {compose(e.overrides).env.minatar_obs for e in entries} == {MinAtarObs.frames}
    args, overrides = launch_study.parse_args(["run", "--sweep-dir", str(tmp_path), "--", "model.kind=muzero"])
    with pytest.raises(LaunchError, match="model.kind"):
        launch_study.study_entries(args, overrides, muzero_nlayer=2)
    with pytest.raises(SystemExit):
        launch_study.parse_args(["run", "--seeds", "0"])


# --- the size match, on tiny configs counted by hand ---------------------------------------------------------
# UniZero's transformer: nlayer blocks of 12 D^2 + 13 D (two LayerNorms, qkv, projection, MLP, with biases) and a
# final LayerNorm (2 D). MuZero's trunks: dynamics nlayer residual MLPs of 8 D^2 + 7 D and a LayerNorm, prediction
# one more MLP and a LayerNorm. Encoder, heads and action embedding are the same classes in both.

TINY_BASE = ["+experiment=minatar_study", *STUDY_TINY]


def test_muzero_matches_unizero_by_the_parameters_the_search_runs():
    match = study_plan.match_muzero_nlayer([*TINY_BASE, "model.nlayer=2"], [*TINY_BASE, "model.kind=muzero"])
    assert match.nlayer == 2  # 2 (12 D^2 + 13 D) + 2 D against 3 (8 D^2 + 7 D) + 4 D
    assert match.unizero_params - match.muzero_params == 3 * D
    assert match.tried[2] - match.tried[1] == 8 * D * D + 7 * D
    assert sorted(match.tried) == [1, 2, 3]  # nlayer 2 is below the target, 3 past it: the search stops
    p, q = 256, 64  # the preset's SSL projection: D P + 2 P^2 + 2 P Q weights, 10 P + 3 Q biases and norms
    assert match.muzero_ssl_params == D * p + 2 * p * p + 2 * p * q + 10 * p + 3 * q


def test_a_deeper_unizero_gets_the_nearest_deeper_muzero():
    deep = study_plan.match_muzero_nlayer([*TINY_BASE, "model.nlayer=4"], [*TINY_BASE, "model.kind=muzero"])
    assert deep.nlayer == 5 and deep.unizero_params - deep.muzero_params == 8 * D  # 4 blocks vs 6 MLPs
    shallow = study_plan.match_muzero_nlayer([*TINY_BASE, "model.nlayer=1"], [*TINY_BASE, "model.kind=muzero"])
    assert shallow.nlayer == 1 and shallow.muzero_params - shallow.unizero_params == 4 * D * D + 3 * D


# --- the projection ------------------------------------------------------------------------------------------

def test_a_runs_work_is_counted_from_its_config():
    work = study_plan.run_work(compose(["+experiment=minatar_study"]))
    # 20,000 / 8 envs; 0.25 x 20,000; evaluations at 5k..20k of 8 episodes x 3 games; reanalyze after every 50th
    # of the 2,500 / 25 = 100 phases, 160 windows x H=10 x 3 games each
    assert work == study_plan.RunWork(2_500, 5_000, 4, 24, 2 * 160 * 10 * 3)
    assert study_plan.run_work(compose(["+experiment=minatar_study", "model.kind=muzero"])).reanalyzed_roots == 0
    cost = {"collect_step_busy_s": 0.24, "roots": 24, "update_busy_s": 0.1}
    assert work.busy_s(cost, eval_steps=10) == pytest.approx(2_500 * 0.24 + 5_000 * 0.1 + (4 * 10 * 24 + 9_600) * 0.01)


@pytest.mark.parametrize("hours, slots, wall", [([3, 2, 2, 1], 2, 4), ([5, 1, 1, 1], 2, 5), ([1, 1, 1], 1, 3)])
def test_makespan_of_a_longest_first_queue_by_hand(hours, slots, wall):
    assert study_plan.makespan(hours, slots) == wall


def fake_bench(path: Path, entries: list[JobEntry], update_s: float = 0.1, step_s: float = 0.2) -> Path:
    costs = {study_plan.cost_key(e): {"update_busy_s": update_s, "collect_step_busy_s": step_s, "roots": 24,
                                      "overrides": e.overrides} for e in entries}
    path.write_text(json.dumps({"measured": "now", "load_average": [4.0, 4.0, 4.0], "costs": costs,
                                "machine": {"cpu": "test CPU", "cpu_flags": "test CPU, flags avx2"}}))
    return path


def test_plan_prints_every_run_the_sizes_and_the_projected_time(tmp_path, capsys):
    argv = ["--seeds", "0", "1", "--muzero-nlayer", "2"]
    args, _ = launch_study.parse_args(["plan", *argv])
    _, entries = launch_study.study_entries(args, [])
    bench = fake_bench(tmp_path / "bench.json", entries)
    assert launch_study.main(["plan", *argv, "--bench", str(bench), "--eval-steps", "0"]) == 0
    out = capsys.readouterr().out
    for e in entries:
        assert f"{e.name} " in out and " ".join(e.overrides) in out
    assert "group nl2_kind-muzero_recipe-small-budget: muzero, 3 games, " in out and "SSL projection" in out
    configs = {e.name: compose(e.overrides) for e in entries}
    hours, wall = study_plan.project(entries, configs, study_plan.read_bench(bench), 2, 0)
    assert hours["nl4_s0"] == pytest.approx((2_500 * 0.2 + 5_000 * 0.1 + 9_600 * 0.2 / 24) / 3600)
    assert f"idle cores: {wall:.1f} h" in out and "test CPU" in out
    # the same costs everywhere: MuZero has no reanalyze, so its runs are the shortest and start last
    assert out.index("\n  st_MinAtarSeaquest_nl2_s1 ") < out.index("\n  nl2_kind-muzero_recipe-small-budget_s0 ")
    args.bench = fake_bench(tmp_path / "slow_muzero.json", entries)
    slow = study_plan.read_bench(args.bench)
    slow["costs"]["muzero_multitask_suite_nl2"]["update_busy_s"] = 1.0
    args.bench.write_text(json.dumps(slow))
    ordered, _, hours = launch_study.longest_first(args, entries, configs)
    assert [e.name for e in ordered[:2]] == ["nl2_kind-muzero_recipe-small-budget_s0", "nl2_kind-muzero_recipe-small-budget_s1"]
    assert [hours[e.name] for e in ordered] == sorted(hours.values(), reverse=True)
    partial = study_plan.read_bench(bench)
    del partial["costs"]["muzero_multitask_suite_nl2"]
    with pytest.raises(LaunchError, match="no costs for muzero_multitask_suite_nl2"):
        study_plan.project(entries, configs, partial, 2, 0)
    other = study_plan.read_bench(bench)
    other["costs"]["muzero_multitask_suite_nl2"]["overrides"].append("env.minatar_obs=frames")
    with pytest.raises(LaunchError, match="measured on other overrides"):
        study_plan.project(entries, configs, other, 2, 0)
    bench.write_text("{}")
    with pytest.raises(LaunchError, match="not a `python -m launch.study bench` file"):
        study_plan.read_bench(bench)


@pytest.mark.slow
def test_bench_measures_busy_costs_of_each_run_kind(tmp_path):
    entries = [JobEntry(name="nl1_s0", nlayer=1, seed=0, run_dir="", overrides=[*TINY_BASE, "model.nlayer=1"]),
               JobEntry(name="nl1_s1", nlayer=1, seed=1, run_dir="", overrides=[*TINY_BASE, "model.nlayer=1"])]
    data = study_plan.measure_costs(entries, tmp_path / "bench.json", updates=1, steps=1)
    assert list(data["costs"]) == ["unizero_multitask_suite_nl1"]  # one bench per kind, not per seed
    cost = data["costs"]["unizero_multitask_suite_nl1"]
    assert cost["roots"] == 2 * 3 and cost["update_busy_s"] > 0 and cost["collect_step_busy_s"] > 0
    assert study_plan.read_bench(tmp_path / "bench.json")["costs"] == data["costs"]


def _fake_run(sweep_dir: Path, name: str, job_ids: list[str], env_steps: int, status: str = "done") -> Path:
    """A run folder as the launcher leaves it, with each job's submitit logs."""
    run_dir = sweep_dir / "runs" / name
    (run_dir / "metrics").mkdir(parents=True)
    (run_dir / "checkpoints").mkdir()
    (run_dir / "checkpoints" / "big.pt").write_bytes(b"x" * 64)
    (run_dir / "run.json").write_text(json.dumps({"status": status, "env_steps": env_steps}))
    (run_dir / "config.yaml").write_text("seed: 0\n")
    (run_dir / "metrics" / "eval.csv").write_text("env_steps,return\n0,1.0\n")
    events = [{"state": "running", "job_id": j} for j in job_ids] + [{"state": "done"}]
    (run_dir / "launch.json").write_text(json.dumps({"state": "done", "events": events}))
    for job in job_ids:
        logs = sweep_dir / "submitit" / job
        logs.mkdir(parents=True)
        (logs / f"{job}_0_log.out").write_text(f"[train] printed by job {job}\n")
        (logs / f"{job}_0_log.err").write_text(f"warning from job {job}\n")
    return run_dir


def test_export_copies_finished_runs_small_files_and_console_log_and_keeps_earlier_runs(tmp_path, capsys):
    sweep_dir, dest = tmp_path / "sweep", tmp_path / "docs" / "runs"
    _fake_run(sweep_dir, "nl2_s0", ["101", "205"], 20000)  # started, then resumed by a second job
    copied = launch_study.export(sweep_dir, dest)
    assert [p.name for p in copied] == ["nl2_s0"]
    files = sorted(str(p.relative_to(dest)) for p in dest.rglob("*") if p.is_file())
    assert files == ["nl2_s0/config.yaml", "nl2_s0/console.log", "nl2_s0/metrics/eval.csv", "nl2_s0/run.json"]
    log = (dest / "nl2_s0" / "console.log").read_text()
    order = ["printed by job 101", "warning from job 101", "printed by job 205", "warning from job 205"]
    assert [log.index(line) for line in order] == sorted(log.index(line) for line in order)

    # the next session's sweep folder is new: it holds another run, and the first one's copy must stay
    other = tmp_path / "sweep2"
    _fake_run(other, "nl1_s0", ["300"], 5000)
    _fake_run(other, "nl4_s0", ["301"], 2500, status="running")  # still training: not a result yet
    assert [p.name for p in launch_study.export(other, dest)] == ["nl1_s0", "nl2_s0"]
    assert (dest / "nl2_s0" / "console.log").read_text() == log
    assert "left out 1 unfinished run(s): nl4_s0 (running)" in capsys.readouterr().out


def test_export_refuses_a_target_that_holds_other_files(tmp_path):
    sweep_dir, dest = tmp_path / "sweep", tmp_path / "out"
    _fake_run(sweep_dir, "nl2_s0", ["1"], 100)
    (dest / "notes").mkdir(parents=True)
    with pytest.raises(LaunchError, match="notes, which is not a run folder"):
        launch_study.export(sweep_dir, dest)
