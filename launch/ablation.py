"""The ablation of the defaults chosen without a learning check, one at a time, on MinAtar.

    python -m launch.ablation --sweep-dir docs/ablation            # 15 local jobs, two at once, resumable
    python -m launch.ablation --sweep-dir docs/ablation --dry-run  # the manifest only

Each arm changes one default of ``+experiment=minatar_cpu`` (MinAtar's planes, 20,000 env steps per game,
evaluations every 5,000) and leaves every other key at the default; every arm trains one multitask model on
``--suite`` (minatar3: Breakout, SpaceInvaders, Seaquest) for each of ``--seeds``:

=================  ==================================  =================================================
arm                override                            what it undoes
=================  ==================================  =================================================
default            (none)                              the defaults: group_kl, betas (0.9, 0.95), reanalyze
latent_l2_sum      train.latent_loss=l2_sum            the paper's eq. 3 as written: squared L2, summed
latent_mse         train.latent_loss=mse               the earlier default: squared error, mean over dims
adam_beta2_0.999   train.adam_beta2=0.999              AdamW's usual beta2 (LightZero/nanoGPT use 0.95)
reanalyze_off      train.reanalyze_freq=0              no buffer reanalyze
=================  ==================================  =================================================

The rotary positions with a sliding window have no switch: the search's unbounded depth relies on them
(relative distances inside the trained window), and the learned absolute positions they replaced are gone.

Runs live in ``DIR/runs/nl2[_<key>-<value>]_s<seed>`` (e.g. ``nl2_latent_loss-l2-sum_s0``; the default arm is
``nl2_s<seed>``); rerunning the same command resumes unfinished runs from their
checkpoints and skips finished ones (``launch.sweep``'s manifest). ``python -m launch.status DIR`` shows
progress; ``python -m analysis.learning_check --group ARM=DIR/runs/...`` draws any arms against each other.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from launch import sweep
from launch.manifest import LaunchError

PRESET = "+experiment=minatar_cpu"
ARMS: dict[str, list[str]] = {
    "default": [],
    "latent_l2_sum": ["train.latent_loss=l2_sum"],
    "latent_mse": ["train.latent_loss=mse"],
    "adam_beta2_0.999": ["train.adam_beta2=0.999"],
    "reanalyze_off": ["train.reanalyze_freq=0"],
}


def parse_args(argv: list[str]) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m launch.ablation", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--sweep-dir", type=Path, required=True)
    p.add_argument("--suite", default="minatar3", help="conf/tasks suite, at least 3 games (%(default)s)")
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2], help="(%(default)s)")
    p.add_argument("--arms", nargs="+", default=list(ARMS), choices=list(ARMS), help="(all)")
    p.add_argument("--max-parallel", type=int, default=2, help="jobs at once (%(default)s)")
    p.add_argument("--cpus-per-job", type=int, default=1, help="torch threads per job (%(default)s)")
    p.add_argument("--dry-run", action="store_true", help="write the manifest only")
    return p.parse_args(argv)


def ablation_entries(args: argparse.Namespace) -> tuple[argparse.Namespace, list]:
    """The sweep options and one job per arm x seed, arm by arm (a stopped ablation has whole arms first)."""
    common = ["--suite", args.suite, "--nlayers", "2", "--seeds", *map(str, args.seeds), "--backend", "local",
              "--sweep-dir", str(args.sweep_dir), "--max-parallel", str(args.max_parallel),
              "--cpus-per-job", str(args.cpus_per_job), *(["--dry-run"] if args.dry_run else [])]
    options, _ = sweep.parse_args(common)
    entries = []
    for arm in args.arms:
        grid = ["--grid", *ARMS[arm]] if ARMS[arm] else []
        arm_options, _ = sweep.parse_args([*common, *grid])
        entries += sweep.build_entries(arm_options, [PRESET])
    return options, entries


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    args = parse_args(argv)
    try:
        options, entries = ablation_entries(args)
        return sweep.run_jobs(options, entries, ["python", "-m", "launch.ablation", *argv],
                              {"ablation": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()},
                               "arms": {arm: ARMS[arm] for arm in args.arms}})
    except LaunchError as err:
        print(f"launch.ablation: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
