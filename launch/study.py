"""The MinAtar study (docs/study.md): UniZero multitask vs single-task vs MuZero multitask, and depth.

    python -m launch.study plan                                       # every run, matched sizes, projected time
    python -m launch.study run --sweep-dir sweeps/minatar_study       # 21 local jobs, two at once; rerun resumes
    python -m launch.study analyze --sweep-dir sweeps/minatar_study   # -> docs/study/
    python -m launch.study bench --bench docs/study/bench.json        # re-measure the plan's busy costs

``run`` trains, on the preset ``conf/experiment/minatar_study.yaml`` (minatar3, 20,000 env steps per game for
every run) and for each of --seeds: one UniZero multitask model at each of --multitask-nlayers; one MuZero
multitask model (``model.kind=muzero``, the recipe --muzero-recipe of conf/model_kind/muzero.yaml, by default
``small_budget``: docs/learning.md's check found the paper's recipe at random at this budget) at the nlayer
whose searched-network parameters are closest to UniZero's at --single-task-nlayer (``study_plan.match_muzero_nlayer``;
--muzero-nlayer fixes it instead); one UniZero single-task model per game at --single-task-nlayer, with the
paper's single-task settings (minimal action set, batch in the paper's single:multitask ratio 64:32 over the
preset's per-task batch). The multitask groups keep the preset's per-task batch, MuZero's too (its single-task
256 applies to one-game runs only). Jobs run on the local backend longest first by the projected busy time of
--bench (without it: UniZero multitask deepest first, MuZero, single-task), two at once with one torch thread each. Rerunning ``run`` on the same folder resumes
unfinished runs from their last checkpoints and skips finished ones, across sessions; overrides after ``--``
(e.g. ``env.minatar_obs=frames``) apply to every run and need a new folder.

``plan`` prints each run's name, group and overrides, each group's parameters, and the wall time projected from
the busy costs in --bench (``launch.study_plan``); ``bench`` measures them. ``analyze`` copies each run's small
files (run.json, config.yaml, metrics/*.csv, console.log) to OUT/runs, rolls out the multitask model's latents into
OUT/latents.npz, and draws every figure from those copies, so ``python -m analysis.study docs/study/runs --out
docs/study`` rebuilds them in a fresh clone.
"""
from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path

from analysis.runs import CONFIG_FILE, RUN_FILE, find_run_dirs
from launch import study_plan, sweep
from launch.backends import SUBMITIT_DIR
from launch.job import LAUNCH_FILE
from launch.manifest import RUNS_DIR, JobEntry, LaunchError
from unizero_mt.atomic_io import write_text_atomic
from unizero_mt.config import Config, TrainConfig
from unizero_mt.run_files import read_json

PRESET = "+experiment=minatar_study"
MUZERO = "model.kind=muzero"
SMALL_FILES = (RUN_FILE, CONFIG_FILE, "metrics/*.csv")
CONSOLE_FILE = "console.log"
FINISHED = ("done", "diverged")  # run.json statuses whose curves are a result
BENCH_FILE = Path("docs/study/bench.json")


def parse_args(argv: list[str]) -> tuple[argparse.Namespace, list[str]]:
    split = argv.index("--") if "--" in argv else len(argv)
    p = argparse.ArgumentParser(prog="python -m launch.study", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("command", choices=["run", "plan", "bench", "analyze", "export"],
                   help="run: launch (or resume) the study; plan: print it; bench: measure its costs; "
                   "analyze: export + figures; export: small files only")
    p.add_argument("--sweep-dir", type=Path, default=Path("sweeps/minatar_study"), help="(%(default)s)")
    p.add_argument("--out", type=Path, default=Path("docs/study"), help="analyze/export target (%(default)s)")
    p.add_argument("--suite", default="minatar3", help="conf/tasks suite (%(default)s)")
    p.add_argument("--multitask-nlayers", type=int, nargs="+", default=[1, 2, 4], help="(%(default)s)")
    p.add_argument("--single-task-nlayer", type=int, default=2,
                   help="UniZero single-task nlayer, and the UniZero size MuZero is matched to (%(default)s)")
    p.add_argument("--muzero-nlayer", type=int, help="MuZero's nlayer (default: matched by parameters)")
    p.add_argument("--muzero-recipe", default="small_budget", help="MuZero's train.recipe (%(default)s)")
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2], help="(%(default)s)")
    p.add_argument("--max-parallel", type=int, default=2, help="jobs at once (%(default)s)")
    p.add_argument("--cpus-per-job", type=int, default=1, help="torch threads per job (%(default)s)")
    p.add_argument("--dry-run", action="store_true", help="run: write the manifest only")
    p.add_argument("--bench", type=Path, default=BENCH_FILE,
                   help="plan: busy costs to project from; bench: where to write them (%(default)s)")
    p.add_argument("--eval-steps", type=int, default=500,
                   help="plan: batched search steps assumed per evaluation (the longest episode; %(default)s)")
    p.add_argument("--reps", type=int, default=2000, help="analyze: bootstrap resamples (%(default)s)")
    args = p.parse_args(argv[:split])
    if len(args.seeds) < 2 and args.command in ("run", "plan"):
        p.error(f"--seeds: the study needs at least 2 seeds for its confidence intervals, got {args.seeds}")
    if args.muzero_nlayer is not None and args.muzero_nlayer < 1:
        p.error(f"--muzero-nlayer: must be >= 1, got {args.muzero_nlayer}")
    return args, argv[split + 1:]


def single_task_batch(overrides: list[str]) -> int:
    """The multitask per-task batch of the preset, scaled by the paper's single-task ratio (64 vs 32)."""
    from unizero_mt.hydra_app import compose

    per_task = compose([PRESET, *overrides]).train.task_batch_size
    return per_task * sweep.SINGLE_TASK_BATCH // TrainConfig.task_batch_size


def muzero_match(args: argparse.Namespace, overrides: list[str]) -> study_plan.SizeMatch:
    """MuZero multitask's size against UniZero multitask at --single-task-nlayer, on the study's config."""
    base = [PRESET, f"tasks={args.suite}", *overrides]
    return study_plan.match_muzero_nlayer([*base, f"model.nlayer={args.single_task_nlayer}"], [*base, MUZERO])


def study_entries(args: argparse.Namespace, overrides: list[str],
                  muzero_nlayer: int | None = None) -> tuple[argparse.Namespace, list[JobEntry]]:
    """The sweep options and the jobs: UniZero multitask at each nlayer (deepest first), MuZero multitask at
    ``muzero_nlayer`` (default: --muzero-nlayer, else the parameter match), then single-task."""
    common = ["--suite", args.suite, "--seeds", *map(str, args.seeds), "--backend", "local",
              "--sweep-dir", str(args.sweep_dir), "--max-parallel", str(args.max_parallel),
              "--cpus-per-job", str(args.cpus_per_job), *(["--dry-run"] if args.dry_run else [])]
    multitask, _ = sweep.parse_args([*common, "--nlayers", *map(str, sorted(args.multitask_nlayers, reverse=True))])
    base = [PRESET, *overrides]
    sweep.check_overrides(base)
    if any(sweep.override_key(o) == "model.kind" for o in overrides):
        raise LaunchError("training override model.kind: the study sets each group's world model")
    if muzero_nlayer is None:
        muzero_nlayer = args.muzero_nlayer or muzero_match(args, overrides).nlayer
    muzero, _ = sweep.parse_args([*common, "--nlayers", str(muzero_nlayer), "--grid", MUZERO,
                                  f"train.recipe={args.muzero_recipe}"])
    single, _ = sweep.parse_args([*common, "--nlayers", str(args.single_task_nlayer), "--single-task"])
    batch = f"train.task_batch_size={single_task_batch(overrides)}"
    entries = (sweep.build_entries(multitask, base) + sweep.build_entries(muzero, base)
               + sweep.build_entries(single, sweep.merge_overrides(base, [batch], overrides)))
    return multitask, entries


def longest_first(args: argparse.Namespace, entries: list[JobEntry],
                  configs: dict[str, Config]) -> tuple[list[JobEntry], dict | None, dict[str, float] | None]:
    """The jobs sorted by projected busy time, longest first, with the bench and the hours, where --bench holds
    costs for every run; otherwise as ``study_entries`` orders them (deepest UniZero multitask first)."""
    if not args.bench.is_file():
        return entries, None, None
    bench = study_plan.read_bench(args.bench)
    try:
        hours, _ = study_plan.project(entries, configs, bench, args.max_parallel, args.eval_steps)
    except LaunchError as err:
        print(f"[study] jobs in the default order: {err}")
        return entries, None, None
    return sorted(entries, key=lambda e: -hours[e.name]), bench, hours


def print_plan(args: argparse.Namespace, overrides: list[str]) -> None:
    """Every run (name, group, overrides), each group's parameters, and the projected wall time."""
    from unizero_mt.hydra_app import compose

    match = None if args.muzero_nlayer else muzero_match(args, overrides)
    _, entries = study_entries(args, overrides, args.muzero_nlayer or match.nlayer)  # type: ignore[union-attr]
    configs = {e.name: compose(e.overrides) for e in entries}
    entries, bench, hours = longest_first(args, entries, configs)
    print(f"[plan] {len(entries)} runs on {args.suite}, seeds {args.seeds}, {args.max_parallel} at once, "
          f"in launch order ({'longest first, from the projection' if hours else 'no projection'}):")
    for e in entries:
        print(f"  {e.name:34s} group {e.group:16s} {' '.join(e.overrides)}")
    first = configs[entries[0].name]
    steps = sorted({c.train.env_steps for c in configs.values()})
    print(f"[plan] env steps per game: {steps} (every run); evaluation every {first.eval.interval}, "
          f"checkpoint every {first.train.checkpoint_interval}")
    seen: set[str] = set()
    for e in entries:
        if e.group in seen:
            continue
        seen.add(e.group)
        searched, ssl = study_plan.searched_parameters(configs[e.name])
        cfg = configs[e.name]
        games = e.game or f"{len(cfg.tasks.games)} games"
        print(f"[plan] group {e.group}: {cfg.model.kind.value}, {games}, {searched:,} "
              f"parameters searched{f' + {ssl:,} SSL projection (training only)' if ssl else ''}, batch "
              f"{cfg.train.task_batch_size} per game, {cfg.train.optimizer.value} lr {cfg.train.lr:g}")
    if match is not None:
        print(f"[plan] size match: {match.line(args.single_task_nlayer)}")
    if bench is None or hours is None:
        print(f"[plan] no projected time: no costs in {args.bench} (`python -m launch.study bench` writes them)")
        return
    wall = study_plan.makespan([hours[e.name] for e in entries], args.max_parallel)
    cap = first.eval.max_episode_steps
    _, wall_cap = study_plan.project(entries, configs, bench, args.max_parallel, cap)
    facts = bench["machine"]
    print(f"[plan] busy costs from {args.bench} (measured {bench['measured']}: {facts['cpu_flags']}, "
          f"load average {bench['load_average'][0]:.1f} at the end):")
    for e in entries:
        print(f"  {e.name:34s} {hours[e.name]:5.2f} h busy")
    print(f"[plan] projected wall time, {args.max_parallel} jobs at once on idle cores: {wall:.1f} h "
          f"({sum(hours.values()):.1f} run-hours; {args.eval_steps} search steps per evaluation), {wall_cap:.1f} h "
          f"if every evaluation runs to eval.max_episode_steps={cap}")


def bench(args: argparse.Namespace, overrides: list[str]) -> None:
    _, entries = study_entries(args, overrides)
    study_plan.measure_costs(entries, args.bench)
    print(f"[study] wrote {args.bench}")


def console_log(run_dir: Path) -> str:
    """What the run printed: stdout then stderr of each launcher job that ran it, in launch order (submitit
    keeps them under the sweep's ``submitit/<job id>/``); empty for a run that no launcher started."""
    events = read_json(run_dir / LAUNCH_FILE).get("events", [])
    job_ids = dict.fromkeys(str(e["job_id"]) for e in events if e.get("job_id"))
    jobs = run_dir.parent.parent / SUBMITIT_DIR
    parts = []
    for job in job_ids:
        for stream in ("out", "err"):
            log = jobs / job / f"{job}_0_log.{stream}"
            if log.is_file():
                parts.append(f"==> job {job}, std{stream} <==\n{log.read_text(errors='replace')}")
    return "".join(parts)


def export(sweep_dir: Path, dest: Path) -> list[Path]:
    """Copy every finished run's small files (not checkpoints or replay) and its console log to ``dest/<run>/``.

    A run still training (or stopped, to resume) is left out and named: its half-budget curve is not a result.
    Each run's copy replaces its earlier one whole; runs already in ``dest`` that the sweep no longer holds
    stay, so a study exported session by session keeps the runs committed before."""
    found = find_run_dirs(sweep_dir / RUNS_DIR if (sweep_dir / RUNS_DIR).is_dir() else sweep_dir)
    if not found:
        raise LaunchError(f"--sweep-dir {sweep_dir}: no run folders with a {RUN_FILE}")
    status = {run_dir: read_json(run_dir / RUN_FILE).get("status", "?") for run_dir in found}
    run_dirs = [run_dir for run_dir in found if status[run_dir] in FINISHED]
    unfinished = [f"{run_dir.name} ({status[run_dir]})" for run_dir in found if run_dir not in run_dirs]
    if unfinished:
        print(f"[export] left out {len(unfinished)} unfinished run(s): {', '.join(unfinished)}")
    entries = [p for p in dest.iterdir() if not p.name.startswith(".")] if dest.is_dir() else []
    stale = [p for p in entries if not (p / RUN_FILE).is_file()]
    if stale:
        raise LaunchError(f"--out {dest}: holds {stale[0].name}, which is not a run folder; pick an empty folder")
    dest.mkdir(parents=True, exist_ok=True)
    for run_dir in run_dirs:
        tmp = dest / f".{run_dir.name}.tmp"
        shutil.rmtree(tmp, ignore_errors=True)
        for pattern in SMALL_FILES:
            for path in run_dir.glob(pattern):
                target = tmp / path.relative_to(run_dir)
                target.parent.mkdir(parents=True, exist_ok=True)
                shutil.copy2(path, target)
        log = console_log(run_dir)
        if log:
            write_text_atomic(tmp / CONSOLE_FILE, log)
        shutil.rmtree(dest / run_dir.name, ignore_errors=True)
        tmp.rename(dest / run_dir.name)
    return sorted(p for p in dest.iterdir() if (p / RUN_FILE).is_file())


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    args, overrides = parse_args(argv)
    try:
        if args.command == "run":
            from unizero_mt.hydra_app import compose

            options, entries = study_entries(args, overrides)
            entries, _, _ = longest_first(args, entries, {e.name: compose(e.overrides) for e in entries})
            return sweep.run_jobs(options, entries, ["python", "-m", "launch.study", *argv],
                                  {"study": {k: str(v) if isinstance(v, Path) else v for k, v in vars(args).items()},
                                   "overrides": overrides})
        if args.command == "plan":
            print_plan(args, overrides)
            return 0
        if args.command == "bench":
            bench(args, overrides)
            return 0
        copied = export(args.sweep_dir, args.out / RUNS_DIR)
        print(f"[study] copied the small files of {len(copied)} run(s) to {args.out / RUNS_DIR}")
    except LaunchError as err:
        print(f"launch.study: error: {err}", file=sys.stderr)
        return 2
    if args.command == "analyze":
        from analysis.study import LATENTS_FILE, load_study, study_latents, write_study

        study_latents(load_study(args.sweep_dir), args.out)  # from the checkpoint, which the copies lack
        figures = write_study(args.out / RUNS_DIR, args.out, reps=args.reps)
        print(f"[study] {', '.join(f'{s}.png' for s in figures)} and results.md in {args.out}"
              + ("" if "tsne" in figures else f"; no t-SNE: no multitask checkpoint and no {LATENTS_FILE}"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
