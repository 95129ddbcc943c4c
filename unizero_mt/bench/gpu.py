"""The paper-size profile for one GPU: collection and learner throughput, memory, projected wall time.

    python -m unizero_mt.bench gpu [--json OUT] [--baseline OLD] [--quick]

atari8, nlayer 12 (multitask model: D=768, 12 heads, 256 encoder channels), 8 envs per task,
50 simulations, 8 x 32 windows of H=10. Projects the wall time of atari8 x 400k env steps per task
at replay ratio 0.25 (collection and updates alternate in one process; evaluation not included).
Also times the search tree alone (64 roots x 18 actions x 50 simulations, fake model) both ways a
search can run, to confirm on the GPU which is faster there. Designed to finish in a few minutes
on an H100-class GPU; ``--quick`` shrinks everything so the same code path can be checked on a CPU.
"""
from __future__ import annotations

import argparse

from unizero_mt.bench.collect import measure_collect
from unizero_mt.bench.common import add_common_args, report, setup
from unizero_mt.bench.search import tree_overhead_both_ways
from unizero_mt.bench.train import measure_train
from unizero_mt.config import SearchConfig
from unizero_mt.hydra_app import compose

PAPER = ["tasks=atari8", "model=multitask", "env.num_envs=8", "search.num_simulations=50",
         "train.task_batch_size=32"]
QUICK = ["tasks=atari2", "+experiment=smoke", "env.num_envs=2", "search.num_simulations=4",
         "train.task_batch_size=2"]
ENV_STEPS_PER_TASK = 400_000


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_common_args(parser)
    parser.add_argument("--collect-steps", type=int, default=20)
    parser.add_argument("--updates", type=int, default=20)
    parser.add_argument("--quick", action="store_true", help="tiny sizes: check the code path on a CPU")
    args = parser.parse_args()
    device = setup(args)
    overrides = QUICK if args.quick else PAPER
    cfg = compose([*overrides, f"train.device={device}"])
    steps, updates = (2, 2) if args.quick else (args.collect_steps, args.updates)
    roots, sims = (8, 4) if args.quick else (64, 50)
    trees = tree_overhead_both_ways(roots, 18, SearchConfig(num_simulations=sims), cfg.train.horizon - 1
                                    - cfg.search.infer_context, 3, device)
    collect = measure_collect(cfg, device, steps, warmup=2)
    learn = measure_train(cfg, device, updates, warmup=2)
    tasks = len(cfg.tasks.games)
    collect_h = tasks * ENV_STEPS_PER_TASK / collect["env_steps_per_s"] / 3600
    total_updates = cfg.train.replay_ratio * ENV_STEPS_PER_TASK
    train_h = total_updates / learn["updates_per_s"] / 3600
    numbers = {"collect_env_steps_per_s": collect["env_steps_per_s"],
               "collect_peak_memory_mb": collect["peak_memory_mb"],
               "tree_share_of_search": collect["tree_share_of_search"],
               "updates_per_s": learn["updates_per_s"], "samples_per_s": learn["samples_per_s"],
               "train_peak_memory_mb": learn["peak_memory_mb"],
               "projected_collect_hours": collect_h, "projected_train_hours": train_h,
               "projected_total_hours": collect_h + train_h}
    numbers.update({f"collect_{k}": v for k, v in collect.items() if k.startswith("split_")})
    numbers.update({f"train_{k}": v for k, v in learn.items() if k.startswith("split_")})
    for way, t in trees.items():
        numbers.update({f"tree_{way}_us_per_sim": t["us_per_sim"], f"tree_{way}_kernels_per_sim": t["kernels_per_sim"]})
    report("gpu profile", {"overrides": overrides, "env_steps_per_task": ENV_STEPS_PER_TASK,
                           "replay_ratio": cfg.train.replay_ratio}, numbers, args, device)


if __name__ == "__main__":
    main()
