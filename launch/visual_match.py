"""The VisualMatch comparison (docs/visual_match.md): success rate against memory length, per world model.

    python -m launch.visual_match run --sweep-dir sweeps/visual_match [--budget cpu|paper]
        [--memory-lengths 1 20 60] [--kinds unizero muzero] [--seeds 0 1] [--env-steps N] [-- training overrides]
    python -m launch.visual_match export --sweep-dir sweeps/visual_match     # small files -> docs/visual_match/runs
    python -m launch.visual_match summary [--out docs/visual_match]         # results.md + figures from the copies
    python -m launch.visual_match plan --probe RUN_DIR --bench BENCH.json     # projected wall time of a run grid

``run`` is one ``launch.sweep`` grid on the local backend: ``model.kind`` x ``env.memory_length`` x seeds,
every run on ``+experiment=visual_match`` (H and the search context follow the memory length) with the same
env steps, longest memory first, two jobs at once with one torch thread each. Runs are named
``nl2_kind-<kind>_memory_length-<m>_s<seed>``. Rerunning ``run`` on the same folder resumes unfinished runs
from their checkpoints and skips finished ones.

``--budget cpu`` (the default) sizes the grid to a projected two hours on two idle cores (from
``bench visual_match`` busy costs, not timed): 10,000 env steps per run,
16 windows per update and 16 simulations (``CPU_BUDGET``; the paper's 64 and 50 cost 3-4x more per step).
Both kinds get the same batch: given on the command line, it also wins over MuZero's single-task batch of
256. ``--budget paper`` keeps the preset's values (the paper's table) and its 200,000 env steps.
"""
from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from pathlib import Path

from launch import sweep
from launch.manifest import RUNS_DIR, LaunchError
from launch.study import export

PRESET = "+experiment=visual_match"
KIND_KEY = "model.kind"
CPU_BUDGET = ["train.task_batch_size=16", "search.num_simulations=16", "train.warmup_env_steps=1000",
              "eval.interval=2500", "eval.episodes=32", "train.checkpoint_interval=2500"]
BUDGET_ENV_STEPS = {"cpu": 10_000, "paper": 200_000}


def parse_args(argv: list[str]) -> tuple[argparse.Namespace, list[str]]:
    split = argv.index("--") if "--" in argv else len(argv)
    p = argparse.ArgumentParser(prog="python -m launch.visual_match", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("command", choices=["run", "export", "summary", "plan"])
    p.add_argument("--sweep-dir", type=Path, default=Path("sweeps/visual_match"))
    p.add_argument("--out", type=Path, default=Path("docs/visual_match"), help="export/summary target (%(default)s)")
    p.add_argument("--memory-lengths", type=int, nargs="+", default=[1, 20, 60], help="(%(default)s)")
    p.add_argument("--kinds", nargs="+", default=["unizero", "muzero"], help="model.kind values (%(default)s)")
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1], help="(%(default)s)")
    p.add_argument("--budget", choices=sorted(BUDGET_ENV_STEPS), default="cpu",
                   help="cpu: ~2 h on 2 cores (CPU_BUDGET); paper: the preset's values (%(default)s)")
    p.add_argument("--env-steps", type=int, help="env steps per run (cpu 10,000; paper 200,000)")
    p.add_argument("--max-parallel", type=int, default=2, help="jobs at once (%(default)s)")
    p.add_argument("--cpus-per-job", type=int, default=1, help="torch threads per job (%(default)s)")
    p.add_argument("--dry-run", action="store_true", help="run: write the manifest only")
    p.add_argument("--probe", type=Path, help="plan: a finished run folder whose eval.csv gives the wall time")
    p.add_argument("--bench", type=Path, help="plan: a `bench visual_match --json` file (cost against H)")
    args = p.parse_args(argv[:split])
    if args.env_steps is None:
        args.env_steps = BUDGET_ENV_STEPS[args.budget]
    if min(args.memory_lengths) < 0:
        p.error(f"--memory-lengths: must be >= 0, got {args.memory_lengths}")
    return args, argv[split + 1:]


def entries(args: argparse.Namespace, overrides: list[str]) -> tuple[argparse.Namespace, list]:
    """The sweep options and its jobs."""
    kinds = list(dict.fromkeys(args.kinds))
    lengths = ",".join(map(str, sorted(set(args.memory_lengths), reverse=True)))  # longest (slowest) first
    options, _ = sweep.parse_args(
        ["--suite", "visual_match", "--nlayers", "2", "--seeds", *map(str, args.seeds), "--backend", "local",
         "--sweep-dir", str(args.sweep_dir), "--max-parallel", str(args.max_parallel),
         "--cpus-per-job", str(args.cpus_per_job), "--grid", f"{KIND_KEY}={','.join(kinds)}", f"env.memory_length={lengths}",
         *(["--dry-run"] if args.dry_run else [])])
    sizing = CPU_BUDGET if args.budget == "cpu" else []
    base = [PRESET, f"train.env_steps={args.env_steps}", *sizing, *overrides]
    sweep.check_overrides(base)
    return options, sweep.build_entries(options, base)


def eval_rows(run_dir: Path) -> list[dict[str, float]]:
    with open(run_dir / "metrics" / "eval.csv", newline="") as f:
        return [{k: float(v) for k, v in row.items() if k != "task"} for row in csv.DictReader(f)]


def run_point(run_dir: Path) -> tuple[str, int, int]:
    """(kind, memory_length, seed) of a run folder, from its saved config."""
    from omegaconf import OmegaConf

    cfg = OmegaConf.load(run_dir / "config.yaml")
    return str(cfg.model.get("kind", "unizero")), int(cfg.env.memory_length), int(cfg.train.seed)


def wilson(successes: float, n: float, z: float = 1.96) -> tuple[float, float]:
    """95% Wilson interval of a success rate: an honest interval even at 0 or 1 and few episodes."""
    if n == 0:
        return math.nan, math.nan
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return centre - half, centre + half


LATE_EVALS = 2  # the "late" column pools each run's last this many evaluations: twice the episodes of the last


def _pooled(rows: list[dict[str, float]]) -> tuple[float, float, float, float]:
    """(episodes, success rate, Wilson 95% low, high) of eval rows pooled by their episodes."""
    n = sum(r["episodes"] for r in rows)
    wins = sum(r["return_mean"] * r["episodes"] for r in rows)
    low, high = wilson(wins, n)
    return n, wins / n, low, high


def summary(out: Path) -> Path:
    """results.md and success_vs_steps.png / success_vs_memory.png, from the exported run folders under
    ``out/runs``: per kind x memory length, the last evaluation's success per seed and pooled over seeds
    (episodes pooled, Wilson 95% CI), and the last ``LATE_EVALS`` evaluations pooled likewise; a cell whose
    interval lies above 1/3 (what walking to any block without memory gets) shows memory."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs = sorted(p for p in (out / RUNS_DIR).iterdir() if (p / "metrics" / "eval.csv").is_file())
    if not runs:
        raise LaunchError(f"{out / RUNS_DIR}: no exported runs (run `export` first)")
    table: dict[tuple[str, int], list[list[dict[str, float]]]] = {}
    points = [(run, *run_point(run)) for run in runs]
    kinds = sorted({kind for _, kind, _, _ in points})
    memories = sorted({memory for _, _, memory, _ in points})
    fig, axes = plt.subplots(1, len(kinds), figsize=(5 * len(kinds), 3.8), sharey=True, squeeze=False)
    for run, kind, memory, seed in points:  # a panel per kind, a colour per memory length, a dash per seed
        rows = eval_rows(run)
        table.setdefault((kind, memory), []).append(rows)
        ax = axes[0, kinds.index(kind)]
        ax.plot([r["env_steps"] for r in rows], [r["return_mean"] for r in rows], marker="o", markersize=3,
                color=f"C{memories.index(memory)}", linestyle=("-", "--", ":", "-.")[seed % 4],
                label=f"m={memory} s{seed}")
    for ax, kind in zip(axes[0], kinds):
        ax.axhline(1 / 3, color="grey", linestyle=":", linewidth=1)
        ax.set(title=kind, xlabel="env steps", ylim=(-0.02, 1.02))
        ax.legend(fontsize=7)
    axes[0, 0].set_ylabel("success rate (greedy eval)")
    fig.tight_layout()
    fig.savefig(out / "success_vs_steps.png", dpi=120)
    lines = ["| model.kind | memory_length | env steps | seeds | last eval per seed | last eval pooled (episodes) | "
             "95% CI (Wilson) | last 2 evals pooled (episodes) | 95% CI (Wilson) | above 1/3 |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    fig, ax = plt.subplots(figsize=(5, 3.5))
    for kind in sorted({k for k, _ in table}):
        xs, ys, lo, hi = [], [], [], []
        for (k, memory), per_seed in sorted(table.items()):
            if k != kind:
                continue
            n, rate, low, high = _pooled([rows[-1] for rows in per_seed])
            late_n, late, late_low, late_high = _pooled([r for rows in per_seed for r in rows[-LATE_EVALS:]])
            steps = "/".join(str(int(rows[-1]["env_steps"])) for rows in per_seed)
            seeds = " / ".join(f"{rows[-1]['return_mean']:.2f}" for rows in per_seed)
            verdict = "yes" if late_low > 1 / 3 else ("below" if late_high < 1 / 3 else "no")
            lines.append(f"| {kind} | {memory} | {steps} | {len(per_seed)} | {seeds} | {rate:.2f} ({int(n)}) | "
                         f"[{low:.2f}, {high:.2f}] | {late:.2f} ({int(late_n)}) | [{late_low:.2f}, {late_high:.2f}] | "
                         f"{verdict} |")
            xs.append(memory), ys.append(rate), lo.append(rate - low), hi.append(high - rate)
        ax.errorbar(xs, ys, yerr=[lo, hi], marker="o", capsize=3, label=kind)
    ax.axhline(1 / 3, color="grey", linestyle=":", label="memoryless (1/3)")
    ax.set(xlabel="memory length", ylabel="success rate, last eval", ylim=(-0.02, 1.02))
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "success_vs_memory.png", dpi=120)
    path = out / "results.md"
    path.write_text("\n".join(["# VisualMatch: success rate at the end of training", "",
                               "Above 1/3: the Wilson interval of the last 2 evaluations lies above 1/3 (memory); "
                               "below: under it; no: it contains 1/3.", "", *lines, ""]))
    return path


def plan(args: argparse.Namespace) -> None:
    """Project the grid's wall time: the probe's measured seconds per env step, scaled to each memory length by
    the bench's busy cost of a collection step and of the updates it owes (replay ratio) at that H."""
    from omegaconf import OmegaConf

    if not (args.probe and args.bench):
        raise LaunchError("plan needs --probe RUN_DIR and --bench BENCH.json")
    rows = eval_rows(args.probe)
    cfg = OmegaConf.load(args.probe / "config.yaml")
    probe_h = int(cfg.train.horizon)
    wall_per_step = rows[-1]["wall_time_s"] / rows[-1]["env_steps"]
    bench = json.loads(args.bench.read_text())["numbers"]
    ratio, roots = float(cfg.train.replay_ratio), int(cfg.env.num_envs)

    def cost(h: int) -> float:  # busy seconds per env step of one run
        return bench[f"H{h}_search_busy_s"] / roots + ratio * bench[f"H{h}_update_busy_s"]

    if f"H{probe_h}_update_busy_s" not in bench:
        raise LaunchError(f"--bench {args.bench}: has no H={probe_h} (the probe's window); rerun it with that H")
    kinds = len(set(args.kinds))
    total = idle = 0.0
    print(f"probe: {args.probe} (H={probe_h}): {wall_per_step:.3f} s per env step, evals included; "
          f"busy cost {cost(probe_h):.3f} s per env step (bench)")
    for m in sorted(set(args.memory_lengths)):
        h = m + 16
        if f"H{h}_update_busy_s" not in bench:
            raise LaunchError(f"--bench {args.bench}: has no H={h}; rerun it with --horizons ... {h}")
        hours = wall_per_step * cost(h) / cost(probe_h) * args.env_steps / 3600
        alone = cost(h) * args.env_steps / 3600  # a core to itself, no evals
        runs = len(args.seeds) * kinds
        total, idle = total + hours * runs, idle + alone * runs
        print(f"  memory_length {m:3d} (H={h:3d}): {hours:.2f} h per run as loaded as the probe, {alone:.2f} h on a "
              f"core of its own, x {runs} runs")
    print(f"total {total:.1f} run-hours = {total / args.max_parallel:.1f} h wall on {args.max_parallel} parallel jobs as "
          f"loaded as the probe; {idle:.1f} run-hours = {idle / args.max_parallel:.1f} h on {args.max_parallel} idle "
          "cores (other kinds assumed to cost what UniZero does at the same H: an upper bound for MuZero, whose "
          "update unrolls a few steps, not H)")


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    args, overrides = parse_args(argv)
    try:
        if args.command == "run":
            options, jobs = entries(args, overrides)
            return sweep.run_jobs(options, jobs, ["python", "-m", "launch.visual_match", *argv],
                                  {"visual_match": {k: str(v) for k, v in vars(args).items()}, "overrides": overrides})
        if args.command == "export":
            copied = export(args.sweep_dir, args.out / RUNS_DIR)
            print(f"[visual_match] copied the small files of {len(copied)} run(s) to {args.out / RUNS_DIR}")
        elif args.command == "summary":
            print(f"[visual_match] wrote {summary(args.out)} and its figures")
        else:
            plan(args)
    except LaunchError as err:
        print(f"launch.visual_match: error: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
