"""Launch a sweep: layer counts, seeds and any grid of training keys, multitask or single-task.

    python -m launch.sweep --suite atari8 --nlayers 4 8 12 --seeds 0 1 2 --backend slurm \\
        --sweep-dir DIR [--grid KEY=V1,V2 ...] [--single-task] [options] -- <training overrides>

One job per combination (cartesian product of --nlayers, every --grid key and --seeds) trains in
``DIR/runs/<name>``: ``nl{n}[_{key}-{value}...]_s{seed}`` for a multitask run on the whole suite, and
``st_{Game}_nl{n}[...]_s{seed}`` for the single-task runs of --single-task (one per game of the suite,
with the paper's single-task settings). A name without its ``_s{seed}`` (and game) names the run's group.
``DIR/manifest.json`` records the jobs; rerunning the command on the same DIR resumes unfinished runs
from their checkpoints and skips done ones.
"""
from __future__ import annotations

import argparse
import itertools
import os
import re
import sys
from pathlib import Path

from launch.backends import (
    DRY_RUN_SCRIPT,
    NodeSize,
    SlurmOptions,
    partition_nodes,
    require_slurm,
    run_local,
    sbatch_script,
    slurm_job_alive,
    submit_slurm,
)
from launch.job import LAUNCH_FILE, LIVE_STATES
from launch.manifest import RUNS_DIR, JobEntry, LaunchError, Manifest
from unizero_mt.run_files import RUN_FILE, read_json

SWEEP_KEYS = {"model.nlayer": "--nlayers", "train.seed": "--seeds", "tasks": "--suite"}
SINGLE_TASK_BATCH = 64  # appendix B.4: single-task batch size (multitask: train.task_batch_size=32 per task)
# The paper's single-task setting besides the minimal action set (each game's own conf/tasks file). model=single
# sets UniZero's SINGLE_TASK_BATCH; with model.kind=muzero the kind's preset gives MuZero's own (256).
SINGLE_TASK_OVERRIDES = ["model=single"]
MULTITASK, SINGLE_TASK = "multitask", "single-task"


def _cores() -> int:
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


def parse_args(argv: list[str]) -> tuple[argparse.Namespace, list[str]]:
    """Split ``argv`` at ``--``: launcher options before, training overrides after."""
    split = argv.index("--") if "--" in argv else len(argv)
    p = argparse.ArgumentParser(prog="python -m launch.sweep", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--suite", default="atari8", help="task suite: a file name under conf/tasks/ (%(default)s)")
    p.add_argument("--nlayers", type=int, nargs="+", default=[4, 8, 12], help="model.nlayer values (%(default)s)")
    p.add_argument("--seeds", type=int, nargs="+", default=[0], help="train.seed values (%(default)s)")
    p.add_argument("--grid", nargs="+", default=[], metavar="KEY=V1,V2",
                   help="any training key and its values (Hydra sweep syntax); one job per combination")
    p.add_argument("--single-task", action="store_true",
                   help="one run per game of --suite, each alone with the paper's single-task settings "
                   f"({' '.join(SINGLE_TASK_OVERRIDES)}, minimal action set); overrides after -- win")
    p.add_argument("--backend", choices=["slurm", "local"], required=True)
    p.add_argument("--sweep-dir", type=Path, required=True, help="folder for manifest.json and runs/")
    p.add_argument("--max-parallel", type=int, help="jobs running at once (slurm default: all; "
                   "local default: max(1, cores // 2))")
    p.add_argument("--max-requeues", type=int, default=3,
                   help="requeues per job after preemption/timeout (%(default)s)")
    p.add_argument("--dry-run", action="store_true", help="write the manifest (and the sbatch script) only")
    p.add_argument("--rerun-done", action="store_true", help="also resubmit runs whose run.json says done")
    p.add_argument("--force", action="store_true", help="resubmit runs whose launch.json says running/requeued")
    s = p.add_argument_group("resources (Slurm; --time-min, --signal-delay-s and --cpus-per-job also local)")
    s.add_argument("--partition")
    s.add_argument("--account")
    s.add_argument("--qos")
    s.add_argument("--constraint")
    s.add_argument("--gpus-per-job", type=int,
                   help="GPUs per job; the job runs one training process, which uses one of them "
                   "(default: 1 where the partition's nodes have GPUs, else 0: training on CPU)")
    s.add_argument("--cpus-per-job", type=int, help="Slurm --cpus-per-task and torch threads per job "
                   "(default: 8 on slurm, or the partition's largest node's CPUs if fewer; "
                   "max(1, cores // (2 * max-parallel)) locally)")
    s.add_argument("--mem-gb", type=int, default=64, help="(%(default)s)")
    s.add_argument("--time-min", type=int, help="time limit per job and per requeue (default: 1440 on slurm, "
                   "10080 locally)")
    s.add_argument("--signal-delay-s", type=int, default=300,
                   help="seconds before the time limit at which the job checkpoints; saving 8 tasks' replay "
                   "takes a while (%(default)s)")
    s.add_argument("--job-name", help="default: unizero-<suite>")
    s.add_argument("--setup", action="append", default=[], help="shell line run before the job (repeatable)")
    s.add_argument("--sbatch", action="append", default=[], metavar="KEY=VALUE",
                   help="any other sbatch option, e.g. --sbatch exclude=node3 (repeatable)")
    args = p.parse_args(argv[:split])
    _check_args(p, args)
    return args, argv[split + 1:]


def _check_args(p: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    for option, values in (("--nlayers", args.nlayers), ("--seeds", args.seeds)):
        if len(set(values)) != len(values):
            p.error(f"{option}: repeated value in {values}")
    if min(args.nlayers) < 1:
        p.error(f"--nlayers: values must be >= 1, got {args.nlayers}")
    if min(args.seeds) < 0:
        p.error(f"--seeds: values must be >= 0, got {args.seeds}")
    for option in ("max_parallel", "time_min", "mem_gb", "cpus_per_job"):
        value = getattr(args, option)
        if value is not None and value < 1:
            p.error(f"--{option.replace('_', '-')}: must be >= 1, got {value}")
    for option in ("max_requeues", "gpus_per_job", "signal_delay_s"):
        if getattr(args, option) is not None and getattr(args, option) < 0:
            p.error(f"--{option.replace('_', '-')}: must be >= 0, got {getattr(args, option)}")
    _check_gpus(p, args.gpus_per_job)
    if args.time_min is None:
        args.time_min = 1440 if args.backend == "slurm" else 10080
    if args.signal_delay_s >= args.time_min * 60:
        p.error(f"--signal-delay-s: {args.signal_delay_s} s must be shorter than --time-min ({args.time_min} min)")
    bad = [a for a in args.sbatch if "=" not in a]
    if bad:
        p.error(f"--sbatch: expected KEY=VALUE, got {bad}")


def _check_gpus(p: argparse.ArgumentParser, gpus: int | None) -> None:
    """A job runs one training process on one GPU: more GPUs per job would be allocated and never used."""
    if gpus is not None and gpus > 1:
        p.error(f"--gpus-per-job: {gpus} GPUs, but a sweep job runs one training process, which uses one GPU; "
                "use 1 (the sweep's jobs run side by side), or torchrun for one run over several GPUs")


def override_key(override: str) -> str:
    """The key an override sets: ``+experiment=smoke`` -> ``experiment``."""
    return override.lstrip("+~").partition("=")[0]


def _check_key(key: str, where: str) -> None:
    """Keys neither the overrides nor the grid may set: the sweep's own, hydra.*, and resume."""
    if key in SWEEP_KEYS:
        raise LaunchError(f"{where}: the sweep sets {key}; use {SWEEP_KEYS[key]}")
    if key.startswith("hydra."):
        raise LaunchError(f"{where}: hydra.* is not used by launch.sweep; each run's folder is <sweep-dir>/runs/<name>")


def check_overrides(overrides: list[str]) -> None:
    """Reject overrides the sweep sets itself, or that would break resuming after a requeue."""
    for override in overrides:
        key, eq, value = override.lstrip("+~").partition("=")
        if not eq:
            raise LaunchError(f"training override {override!r}: expected key=value (launcher options go before --)")
        _check_key(key, f"training override {override!r}")
        if key == "train.resume" and value.lower() in ("false", "0", "no"):
            raise LaunchError(f"training override {override!r}: requeued jobs must resume; drop it")


def parse_grid(items: list[str], overrides: list[str]) -> dict[str, list[str]]:
    """``["train.lr=1e-4,3e-4", ...]`` -> ``{"train.lr": ["0.0001", "0.0003"], ...}`` (Hydra's sweep syntax)."""
    from hydra.core.override_parser.overrides_parser import OverridesParser
    from hydra.errors import HydraException

    from unizero_mt.config import ConfigError
    from unizero_mt.hydra_app import check_override_keys

    parser = OverridesParser.create()
    grid: dict[str, list[str]] = {}
    for item in items:
        if "=" not in item:
            raise LaunchError(f"--grid {item!r}: no values; expected KEY=V1,V2,... (e.g. train.lr=1e-4,3e-4)")
        try:
            parsed = parser.parse_override(item)
        except HydraException as err:
            raise LaunchError(f"--grid {item!r}: not KEY=V1,V2,... ({str(err).splitlines()[0]})") from None
        key = parsed.get_key_element()
        values = (list(parsed.sweep_string_iterator()) if parsed.is_sweep_override()
                  else [parsed.get_value_element_as_str()])
        _check_key(parsed.key_or_group, f"--grid {item!r}")
        try:
            check_override_keys([item])
        except ConfigError as err:
            raise LaunchError(f"--grid {item!r}: {err}") from None
        if parsed.key_or_group == "train.resume":
            raise LaunchError(f"--grid {item!r}: requeued jobs must resume")
        if key in grid or parsed.key_or_group in {override_key(o) for o in overrides}:
            raise LaunchError(f"--grid {item!r}: {parsed.key_or_group} is set twice (grid or overrides after --)")
        if not all(values) or len(set(values)) != len(values):
            raise LaunchError(f"--grid {item!r}: expected distinct non-empty values, got {values}")
        grid[key] = values
    return grid


def merge_overrides(*groups: list[str]) -> list[str]:
    """The groups in order; a later override of a key replaces an earlier one (and takes its place last)."""
    merged: dict[str, str] = {}
    for group in groups:
        for override in group:
            merged.pop(override_key(override), None)
            merged[override_key(override)] = override
    return list(merged.values())


def _name_parts(grid: dict[str, list[str]]) -> dict[str, str]:
    """Grid key -> its tag in run names: the last dotted part, or the whole key where two would clash."""
    last = [key.lstrip("+~").split(".")[-1] for key in grid]
    return {key: (short if last.count(short) == 1 else key.lstrip("+~").replace(".", "-"))
            for key, short in zip(grid, last)}


def _tag(value: str) -> str:
    return re.sub(r"[^A-Za-z0-9.+-]", "-", value)


def single_task_files(suite: str) -> dict[str, str]:
    """Each game of ``suite`` -> the conf/tasks file that trains it alone: an Atari game with its minimal
    action set, a DMControl task as it is (a continuous action space has no smaller set)."""
    from omegaconf import OmegaConf

    from unizero_mt.hydra_app import CONFIG_DIR
    from unizero_mt.tasks.registry import GAMES, is_continuous

    tasks_dir = Path(CONFIG_DIR) / "tasks"
    suite_file = tasks_dir / f"{suite}.yaml"
    if not suite_file.is_file():
        raise LaunchError(f"--suite {suite}: {suite_file} does not exist")
    alone: dict[str, str] = {}
    for path in sorted(tasks_dir.glob("*.yaml")):
        cfg = OmegaConf.load(path)
        games = list(cfg.get("games") or [])
        if len(games) == 1 and (cfg.get("full_action_space") is False
                                or (games[0] in GAMES and is_continuous(games))):
            alone.setdefault(games[0], path.stem)
    games = list(OmegaConf.load(suite_file).games)
    missing = [g for g in games if g not in alone]
    if missing:
        raise LaunchError(f"--single-task: no file under {tasks_dir} trains {', '.join(missing)} alone "
                          "(games: [<game>], and full_action_space: false for Atari); "
                          "add one like conf/tasks/pong.yaml")
    return {game: alone[game] for game in games}


def build_entries(args: argparse.Namespace, overrides: list[str]) -> list[JobEntry]:
    """One job per (game when single-task) x nlayer x grid values x seed, in that order."""
    runs = args.sweep_dir.absolute() / RUNS_DIR
    grid = parse_grid(args.grid, overrides)
    tags = _name_parts(grid)
    if args.single_task:
        targets = [(f"st_{game}_", game, [f"tasks={file}", *SINGLE_TASK_OVERRIDES])
                   for game, file in single_task_files(args.suite).items()]
    else:
        targets = [("", None, [f"tasks={args.suite}"])]
    entries, seen = [], set()
    for (prefix, game, base), nlayer, values in itertools.product(targets, args.nlayers,
                                                                  itertools.product(*grid.values())):
        point = dict(zip(grid, values))
        point_tags = [f"{tags[k]}-{_tag(v)}" for k, v in point.items()]
        group = "_".join([("st_" if game else "") + f"nl{nlayer}", *point_tags])
        stem = "_".join([f"{prefix}nl{nlayer}", *point_tags])
        for seed in args.seeds:
            name = f"{stem}_s{seed}"
            if name in seen:
                raise LaunchError(f"--grid: two grid points give the run name {name}; use distinct values")
            seen.add(name)
            job_overrides = merge_overrides(base, overrides, [f"{k}={v}" for k, v in point.items()],
                                            [f"model.nlayer={nlayer}", f"train.seed={seed}"])
            entries.append(JobEntry(name=name, nlayer=nlayer, seed=seed, run_dir=str(runs / name),
                                    overrides=job_overrides, backend=args.backend,
                                    mode=SINGLE_TASK if game else MULTITASK, game=game,
                                    grid={k.lstrip("+~"): v for k, v in point.items()}, group=group))
    return entries


def fit_partition(args: argparse.Namespace, cpus: int | None) -> tuple[int, int]:
    """(GPUs, CPUs) per job on Slurm: the defaults where not given (1 GPU where the partition has GPUs, else
    0; at most 8 CPUs), checked against the partition's largest node, since Slurm queues a job no node can
    hold and leaves it pending for good (Reason=PartitionConfig)."""
    gpus = args.gpus_per_job
    if args.backend == "local":
        return gpus or 0, cpus or 1
    where = f"partition {args.partition}" if args.partition else "the default partition"
    nodes = partition_nodes(args.partition)
    if nodes is None:  # no sinfo here (a dry run away from the cluster): Slurm checks at submission
        if gpus is None:
            print(f"[sweep] sinfo could not tell whether {where} has GPUs; --gpus-per-job 1 assumed", flush=True)
        return (1 if gpus is None else gpus), cpus or 8
    if not nodes:
        raise LaunchError(f"--partition {args.partition}: sinfo lists no such partition" if args.partition
                          else "--partition: this cluster has no default partition; name one")
    most = NodeSize(max(n.cpus for n in nodes), max(n.mem_gb for n in nodes), max(n.gpus for n in nodes))
    if gpus is None:
        gpus = min(most.gpus, 1)
        if not gpus:
            print(f"[sweep] {where} has no GPUs (sinfo Gres); --gpus-per-job 0, jobs train on CPU", flush=True)
    if cpus is None:
        cpus = min(8, most.cpus)
    for option, asked, has, unit in (("--gpus-per-job", gpus, most.gpus, "GPUs"), ("--cpus-per-job", cpus, most.cpus,
                                     "CPUs"), ("--mem-gb", args.mem_gb, most.mem_gb, "GB of memory")):
        if asked > has:
            raise LaunchError(f"{option} {asked}: the largest node of {where} has {has:g} {unit}")
    return gpus, cpus


def validate_config(overrides: list[str], option_hint: str) -> None:
    """Compose the job's config now, so a typo fails here and not after hours in the queue."""
    from hydra.errors import HydraException
    from omegaconf.errors import OmegaConfBaseException

    from unizero_mt.config import ConfigError
    from unizero_mt.hydra_app import compose, user_error_line

    try:
        compose(overrides)
    except (HydraException, OmegaConfBaseException) as err:  # the key and the reason, e.g. a value of the wrong type
        raise LaunchError(f"config error ({option_hint}): {user_error_line(err)}") from None
    except ConfigError as err:
        raise LaunchError(f"config error ({option_hint}): {err}") from None


def _local_job_alive(pid: str | int | None) -> bool:
    """Whether a local job's process still runs on this machine (False for a stale record)."""
    try:
        os.kill(int(pid), 0)
    except (TypeError, ValueError, ProcessLookupError):
        return False
    except PermissionError:
        return True
    cmdline = Path(f"/proc/{int(pid)}/cmdline")
    return not cmdline.exists() or b"submitit" in cmdline.read_bytes()


def to_submit(entry: JobEntry, args: argparse.Namespace) -> bool:
    """Skip runs that are finished or still alive elsewhere; say why.

    A local job whose process is gone (the launcher was killed with its jobs) is resubmitted and resumes.
    """
    run_dir = Path(entry.run_dir)
    if read_json(run_dir / RUN_FILE).get("status") == "done" and not args.rerun_done:
        print(f"[sweep] {entry.name}: already done, skipped (--rerun-done to resubmit)")
        entry.mark("done")
        return False
    if args.force:
        return True
    launch = read_json(run_dir / LAUNCH_FILE)
    if launch.get("state") in LIVE_STATES:
        if _job_gone(entry.backend, launch.get("pid") if entry.backend == "local" else launch.get("job_id")):
            print(f"[sweep] {entry.name}: launch.json says {launch['state']} but {entry.backend} job "
                  f"{launch.get('job_id')} is gone; resubmitting (it resumes from its last checkpoint)")
            return True
        print(f"[sweep] {entry.name}: launch.json says {launch['state']} (updated {launch.get('updated')}), "
              "skipped; pass --force if that job is gone")
        return False
    if not launch and entry.state in ("submitted", "running"):
        if _job_gone(entry.backend, entry.job_id):
            print(f"[sweep] {entry.name}: {entry.backend} job {entry.job_id} ended before it started; resubmitting")
            return True
        print(f"[sweep] {entry.name}: {entry.state} as {entry.backend} job {entry.job_id} and not started yet, "
              "skipped; pass --force if that job is gone")
        return False
    return True


def _job_gone(backend: str, job: str | int | None) -> bool:
    """Whether a job is known to have ended: its local process is gone, or Slurm no longer queues or runs it
    (a job killed outright, e.g. its batch shell signalled, leaves launch.json saying running)."""
    if backend == "local":
        return not _local_job_alive(job)
    return slurm_job_alive(None if job is None else str(job)) is False


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    try:
        return launch(argv)
    except LaunchError as err:
        print(f"launch.sweep: error: {err}", file=sys.stderr)
        return 2


def launch(argv: list[str]) -> int:
    """Parse, build the jobs and launch them (see ``run_jobs``)."""
    args, overrides = parse_args(argv)
    check_overrides(overrides)
    entries = build_entries(args, overrides)
    record = {"overrides": overrides}
    return run_jobs(args, entries, ["python", "-m", "launch.sweep", *argv], record)


def run_jobs(args: argparse.Namespace, entries: list[JobEntry], command: list[str], record: dict) -> int:
    """Validate every job's config, update the manifest, then submit (or only plan, with --dry-run).

    ``args`` holds the launcher options; ``record`` is stored with them in the manifest.
    """
    cores = _cores()
    local = args.backend == "local"
    if not local and not args.dry_run:
        require_slurm()
    max_parallel = args.max_parallel or (max(1, cores // 2) if local else len(entries))
    cpus = args.cpus_per_job or (max(1, cores // (2 * max_parallel)) if local else None)
    for entry in entries:
        validate_config(entry.overrides, f"job {entry.name}: --suite {args.suite}, --grid and the overrides after --")

    gpus, cpus = fit_partition(args, cpus)
    args.sweep_dir.mkdir(parents=True, exist_ok=True)
    manifest = Manifest(args.sweep_dir)
    manifest.command = command
    manifest.args = {**{k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()},
                     **record, "max_parallel": max_parallel, "cpus_per_job": cpus,
                     "gpus_per_job": gpus}
    entries = [manifest.add(e) for e in entries]
    todo = [e for e in entries if to_submit(e, args)]
    options = SlurmOptions(partition=args.partition, account=args.account, qos=args.qos,
                           constraint=args.constraint, gpus_per_job=gpus, cpus_per_job=cpus,
                           mem_gb=args.mem_gb, time_min=args.time_min, signal_delay_s=args.signal_delay_s,
                           job_name=args.job_name or f"unizero-{args.suite}", setup=args.setup,
                           sbatch_args=dict(a.split("=", 1) for a in args.sbatch))
    print(f"[sweep] {len(todo)} of {len(entries)} job(s) to {'plan' if args.dry_run else 'launch'} on "
          f"{args.backend}, at most {max_parallel} at once; manifest {manifest.path}", flush=True)
    if args.dry_run:
        for entry in todo:
            entry.mark("dry-run", backend=args.backend)
            print(f"[sweep] {entry.name}: {' '.join(entry.overrides)}")
        if not local and todo:
            script = args.sweep_dir / DRY_RUN_SCRIPT
            script.write_text(sbatch_script(args.sweep_dir, len(todo), options, max_parallel))
            print(f"[sweep] sbatch script written to {script}")
        manifest.save()
        return 0
    manifest.save()
    if not todo:
        return 0
    if local:
        ok = run_local(args.sweep_dir, todo, manifest, options, max_parallel, args.max_requeues)
        return 0 if ok else 1
    submit_slurm(args.sweep_dir, todo, manifest, options, max_parallel, args.max_requeues)
    return 0


if __name__ == "__main__":
    sys.exit(main())
