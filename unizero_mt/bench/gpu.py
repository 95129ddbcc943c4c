"""The paper-size profile for one GPU: collection and learner throughput, memory, projected wall time.

    python -m unizero_mt.bench gpu [--json OUT] [--baseline OLD] [--quick]

atari8, nlayer 12 (multitask model: D=768, 12 heads, 256 encoder channels), 8 envs per task,
50 simulations, 8 x 32 windows of H=10. Projects the wall time of atari8 x 400k env steps per task (``train.env_steps``)
at replay ratio 0.25 (collection and updates alternate in one process; evaluation not included).
Also times the search tree alone (64 roots x 18 actions x 50 simulations, fake model) both ways a
search can run, to confirm on the GPU which is faster there, and the recurrent step eager, replayed
from a captured CUDA graph and under ``torch.compile`` (``bench.step_capture``), and the real search
eager, static-shape and CUDA-graph (``search.static_shapes``, ``search.cuda_graph``). Checks first
(``bench.gpu_checks``): the bf16 value decoding error and the host syncs of an update, a collection
step and a reanalyze. Designed to finish
in a few minutes on an H100-class GPU; ``--quick`` shrinks everything so the same code path can be
checked on a CPU.
"""
from __future__ import annotations

import argparse
import time
import traceback
from typing import Callable

from unizero_mt.bench.collect import measure_collect
from unizero_mt.bench.common import add_common_args, report, setup
from unizero_mt.bench.gpu_checks import gpu_checks
from unizero_mt.bench.search import tree_overhead_both_ways
from unizero_mt.bench.step_capture import search_ways, step_ways
from unizero_mt.bench.train import measure_train
from unizero_mt.config import SearchConfig
from unizero_mt.hydra_app import compose

PAPER = ["tasks=atari8", "model=multitask", "env.num_envs=8", "search.num_simulations=50",
         "train.task_batch_size=32"]
QUICK = ["tasks=atari2", "+experiment=smoke", "train.task_batch_size=2"]


def run_phase(name: str, fn: Callable[[], dict], failures: list[str]) -> dict | None:
    """Run one part of the profile; a failure (e.g. out of memory) is printed and the rest still runs."""
    print(f"[{name}] starting", flush=True)
    start = time.perf_counter()
    try:
        result = fn()
    except Exception:  # one failed part must not lose the numbers of the others
        traceback.print_exc()
        failures.append(name)
        return None
    print(f"[{name}] done in {time.perf_counter() - start:.0f} s", flush=True)
    return result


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
    failures: list[str] = []
    checks = run_phase("checks", lambda: gpu_checks(cfg, device), failures)
    trees = run_phase("tree", lambda: tree_overhead_both_ways(roots, 18, SearchConfig(num_simulations=sims),
                                                              3, device), failures)
    # A CPU checks the code path eagerly: its compile takes minutes and it has no graphs.
    ways = ("eager",) if args.quick and device.type != "cuda" else ("eager", "cuda_graph", "compile")
    step = run_phase("step", lambda: step_ways(cfg, device, ways), failures)
    real = run_phase("search", lambda: search_ways(cfg, device), failures)  # eager, static (graph on CUDA)
    collect = run_phase("collect", lambda: measure_collect(cfg, device, steps, warmup=2), failures)
    learn = run_phase("train", lambda: measure_train(cfg, device, updates, warmup=2), failures)

    numbers: dict[str, float] = {}
    if collect:
        numbers.update({"collect_env_steps_per_s": collect["env_steps_per_s"],
                        "collect_peak_memory_mb": collect["peak_memory_mb"],
                        "tree_share_of_search": collect["tree_share_of_search"],
                        "projected_collect_hours":
                            len(cfg.tasks.games) * cfg.train.env_steps / collect["env_steps_per_s"] / 3600})
    if learn:
        numbers.update({"updates_per_s": learn["updates_per_s"], "samples_per_s": learn["samples_per_s"],
                        "train_peak_memory_mb": learn["peak_memory_mb"],
                        "projected_train_hours":
                            cfg.train.replay_ratio * cfg.train.env_steps / learn["updates_per_s"] / 3600})
    if collect and learn:
        numbers["projected_total_hours"] = numbers["projected_collect_hours"] + numbers["projected_train_hours"]
    for prefix, part in (("collect_", collect), ("train_", learn)):
        numbers.update({prefix + k: v for k, v in (part or {}).items()
                        if k.startswith(("split_", "recurrent_step_", "update_", "matmul_peak"))})
    numbers.update(step or {})
    numbers.update(real or {})
    numbers.update(checks or {})
    for way, t in (trees or {}).items():
        numbers.update({f"tree_{way}_us_per_sim": t["us_per_sim"], f"tree_{way}_kernels_per_sim": t["kernels_per_sim"]})
    report("gpu profile", {"overrides": overrides, "env_steps_per_task": cfg.train.env_steps,
                           "replay_ratio": cfg.train.replay_ratio, "failed": failures}, numbers, args, device)
    if failures:
        raise SystemExit(f"gpu profile: failed parts: {', '.join(failures)} (tracebacks above)")


if __name__ == "__main__":
    main()
