"""Search speed and depth: the tree's own cost per simulation, and a full search with the real model.

The tree cost is measured with a model that costs almost nothing (precomputed evaluations), so
all that is timed is selection, bookkeeping and backup, both ways a search can run (the CPU way
and the accelerator way, see ``unizero_mt.search.interface.host_driven``), with the aten ops each
dispatches per simulation: on a GPU every non-view op is a kernel launch, and a small tree is
bound by launches, so the op count predicts its cost there. It runs with a flat prior and with a
peaked one (logit +4 on one action at every node, a confident policy), and prints the depth
histogram of the nodes the simulations created. The search has no depth cap, so no simulation
reaches one; the histogram shows how deep it plans.

The full search builds a WorldModel and times ``start_search`` + ``run_search``; the part spent
outside ``session.expand`` is the tree's. It also costs the other exact way to plan deep, which
keeps learned absolute positions and rebuilds a node's context from the last ``infer_context``
steps of its path once the path runs out of positions: each such expansion runs the 2C + 2 tokens
of a rebuilt context through the backbone instead of 2, which is timed here as one such pass.
Times are the minimum over repeats, on one thread.
"""
from __future__ import annotations

import argparse
import random
import time
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from unizero_mt.atomic_io import write_json_atomic
from unizero_mt.bench.common import OpCounter, cpu_name, sync
from unizero_mt.config import ModelConfig, SearchConfig
from unizero_mt.model.context import Context
from unizero_mt.model.unizero.search_inference import start_search
from unizero_mt.model.unizero.world_model import WorldModel
from unizero_mt.profiling import StageTimer, TimedSession
from unizero_mt.search.interface import NodeEval, SearchSession, host_driven, tree_size
from unizero_mt.search.mcts import SearchOutput, run_search

PRIORS = {"flat": 0.0, "peaked": 4.0}  # logit added to action 0 at every node
# The deepest node that 2H = 20 learned absolute positions allow after a 4-step context (H - 1 - C):
# the depth a search without rotary positions would be capped at.
ABSOLUTE_POSITION_DEPTH = 5


class TableSession:
    """A fake model: the k-th expansion returns row k of precomputed random tables."""

    def __init__(self, roots: int, actions: int, num_nodes: int, peak: float, device: torch.device):
        g = torch.Generator().manual_seed(0)
        self.num_nodes = num_nodes
        self.reward = (0.1 * torch.randn(num_nodes, roots, generator=g)).to(device)  # [N, R]
        self.logits = (0.1 * torch.randn(num_nodes, roots, actions, generator=g)).to(device)  # [N, R, A]
        self.logits[..., 0] += peak
        self.value = (0.1 * torch.randn(num_nodes, roots, generator=g)).to(device)  # [N, R]
        self.calls = 0

    def root(self) -> NodeEval:
        self.calls = 0
        return NodeEval(torch.zeros_like(self.reward[0]), self.logits[0], self.value[0])

    def expand(self, parent: Tensor, action: Tensor, node: Tensor) -> NodeEval:
        self.calls += 1
        k = self.calls
        return NodeEval(self.reward[k], self.logits[k], self.value[k])


def _search(session: SearchSession, root: NodeEval, legal: Tensor, cfg: SearchConfig, seed: int,
            on_host: bool | None = None) -> SearchOutput:
    return run_search(session, root, legal, cfg, add_noise=True, greedy=False,
                      generator=torch.Generator().manual_seed(seed), on_host=on_host)


def depth_stats(out: SearchOutput) -> dict:
    """Histogram of the created nodes' depths, and the share of simulations deeper than absolute
    positions would allow. Every simulation creates a node (there is no cap to reach)."""
    depth = out.leaf_depth.cpu().numpy()
    return {"depth_histogram": np.bincount(depth.ravel())[1:].tolist(), "max_depth": int(depth.max()),
            "mean_depth": float(depth.mean()),
            "share_past_absolute_position_depth": float((depth > ABSOLUTE_POSITION_DEPTH).mean())}


def tree_overhead(roots: int, actions: int, cfg: SearchConfig, peak: float, repeats: int, device: torch.device,
                  on_host: bool | None = None) -> dict:
    """Seconds per search with the table model, per simulation (whole batch and per root), aten ops /
    kernel launches per simulation, and the depths reached."""
    session = TableSession(roots, actions, tree_size(cfg.num_simulations), peak, device)
    legal = torch.ones(roots, actions, dtype=torch.bool, device=device)
    best = float("inf")
    for i in range(repeats + 1):  # the first run warms up
        root = session.root()
        sync(device)
        start = time.perf_counter()
        out = _search(session, root, legal, cfg, i, on_host)
        sync(device)
        if i:
            best = min(best, time.perf_counter() - start)
    with OpCounter() as counter:
        _search(session, session.root(), legal, cfg, 0, on_host)
    per_sim = best / cfg.num_simulations
    return {"search_s": best, "us_per_sim": per_sim * 1e6, "us_per_sim_per_root": per_sim * 1e6 / roots,
            "ops_per_sim": counter.ops / cfg.num_simulations, "kernels_per_sim": counter.kernels / cfg.num_simulations,
            **depth_stats(out)}


def tree_overhead_both_ways(roots: int, actions: int, cfg: SearchConfig, repeats: int, device: torch.device,
                            peak: float = PRIORS["peaked"]) -> dict[str, dict]:
    """``tree_overhead`` the CPU way and the accelerator way; prints one line each."""
    result = {}
    for name, on_host in (("cpu_way", True), ("accelerator_way", False)):
        t = tree_overhead(roots, actions, cfg, peak, repeats, device, on_host)
        print(f"  {name:15s}: {t['search_s'] * 1e3:6.1f} ms/search, {t['us_per_sim']:5.0f} us per simulation "
              f"({t['us_per_sim_per_root']:.2f} per root), {t['kernels_per_sim']:.0f} kernels "
              f"({t['ops_per_sim']:.0f} aten ops) per simulation, max depth {t['max_depth']}", flush=True)
        result[name] = t
    return result


Expansion = tuple[Tensor, Tensor, Tensor]  # parent [R], action [R], node [R] (long)


def random_context(model_cfg: ModelConfig, roots: int, actions: int, steps: int, device: torch.device) -> Context:
    """A full context of ``steps`` random SimNorm-like latents and actions per root, seeded."""
    g = torch.Generator().manual_seed(0)
    return Context(torch.softmax(torch.randn(roots, steps, model_cfg.latent_dim, generator=g), -1).to(device),
                   torch.randint(0, actions, (roots, steps), generator=g).to(device),
                   torch.full((roots,), steps, dtype=torch.long).to(device))


def random_tree(roots: int, sims: int, actions: int, device: torch.device, seed: int = 0) -> list[Expansion]:
    """``sims`` expansions per root, each of a uniformly drawn existing node: node k is expanded at call k."""
    rng = random.Random(seed)
    sizes = [1] * roots
    tree = []
    for k in range(1, sims + 1):
        parent = [rng.randrange(sizes[r]) for r in range(roots)]
        sizes = [s + 1 for s in sizes]
        tree.append((torch.tensor(parent, device=device), torch.tensor([rng.randrange(actions) for _ in range(roots)],
                                                                       device=device),
                     torch.full((roots,), k, device=device)))
    return tree


@torch.no_grad()
def full_search(model_cfg: ModelConfig, roots: int, actions: int, num_tasks: int, cfg: SearchConfig,
                horizon: int, repeats: int, device: torch.device) -> dict:
    """Seconds per full search (root step + simulations) with the real model, the part outside it,
    and the cost of one rebuilt-context pass (the absolute-position alternative)."""
    torch.manual_seed(0)
    model = WorldModel(model_cfg, num_tasks, actions, horizon=horizon).to(device).eval()
    g = torch.Generator().manual_seed(0)
    frames = torch.randint(0, 256, (roots, 3, 64, 64), dtype=torch.uint8, generator=g).to(device)
    task_ids = (torch.arange(roots) % num_tasks).to(device)
    c = cfg.infer_context
    context = random_context(model_cfg, roots, actions, c, device)
    legal = torch.ones(roots, actions, dtype=torch.bool, device=device)
    rebuilt = torch.randn(roots, 2 * c + 2, model_cfg.latent_dim, generator=g).to(device)
    best: dict = {}
    for i in range(repeats + 1):
        sync(device)
        start = time.perf_counter()
        session, root, _ = start_search(model, frames, task_ids, context, cfg.num_simulations)
        sync(device)
        root_s = time.perf_counter() - start
        timer = StageTimer(device)
        out = _search(TimedSession(session, timer), root, legal, cfg, i)
        sync(device)
        total = time.perf_counter() - start
        cache = model.transformer.new_cache(roots, 2 * c + 2, device, torch.float32)
        t0 = time.perf_counter()
        model.transformer(rebuilt, torch.arange(2 * c + 2, device=device), cache)
        sync(device)
        rebuild_s = time.perf_counter() - t0
        if i and total < best.get("search_s", float("inf")):
            expand_s = timer.totals["search_model"]
            best = {"search_s": total, "root_step_s": root_s, "expand_s": expand_s,
                    "tree_s": total - root_s - expand_s, "expand_ms_per_sim": 1e3 * expand_s / cfg.num_simulations,
                    "rebuild_pass_ms": 1e3 * rebuild_s, **depth_stats(out)}
    return best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--roots", type=int, default=64)
    parser.add_argument("--actions", type=int, default=18)
    parser.add_argument("--simulations", type=int, default=50)
    parser.add_argument("--repeats", type=int, default=5, help="timed runs of the fake-model search")
    parser.add_argument("--model-repeats", type=int, default=2, help="timed runs of the real-model search")
    parser.add_argument("--nlayer", type=int, default=2)
    parser.add_argument("--nhead", type=int, default=8)
    parser.add_argument("--latent-dim", type=int, default=768)
    parser.add_argument("--encoder-channels", type=int, default=64)
    parser.add_argument("--tasks", type=int, default=8)
    parser.add_argument("--horizon", type=int, default=10)
    parser.add_argument("--no-model", action="store_true", help="only the fake-model tree overhead")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--json", help="write the numbers to this path")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    cfg = SearchConfig(num_simulations=args.simulations)
    shape = f"{args.roots} roots x {args.actions} actions x {args.simulations} simulations"
    print(f"search bench on {device} ({cpu_name()}, torch {torch.__version__}, {args.threads} thread(s)): {shape}")
    result: dict = {"device": str(device), "cpu": cpu_name(), "torch": torch.__version__, "threads": args.threads,
                    "roots": args.roots, "actions": args.actions, "search": vars(cfg), "priors": {}}
    for prior, peak in PRIORS.items():
        print(f"tree overhead, fake model, {prior} prior (logit +{peak:g} on one action):", flush=True)
        both = tree_overhead_both_ways(args.roots, args.actions, cfg, args.repeats, device, peak)
        t = both["cpu_way"]
        print(f"  depth histogram of created nodes (depth 1, 2, ...): {t['depth_histogram']}")
        print(f"  simulations that reached a depth cap: 0% (there is none); deeper than "
              f"{ABSOLUTE_POSITION_DEPTH} (the cap of learned absolute positions): "
              f"{100 * t['share_past_absolute_position_depth']:.1f}%")
        result["priors"][prior] = both
    result["tree_overhead"] = result["priors"]["peaked"]["cpu_way" if host_driven(device) else "accelerator_way"]

    if not args.no_model:
        model_cfg = ModelConfig(nlayer=args.nlayer, nhead=args.nhead, latent_dim=args.latent_dim,
                                head_hidden=args.latent_dim, encoder_channels=args.encoder_channels)
        full = full_search(model_cfg, args.roots, args.actions, args.tasks, cfg, args.horizon,
                           args.model_repeats, device)
        print(f"full search, WorldModel nlayer {args.nlayer}, D {args.latent_dim}, nhead {args.nhead}, "
              f"encoder_channels {args.encoder_channels}, {args.tasks} tasks, horizon {args.horizon}:")
        print(f"  {full['search_s'] * 1e3:.0f} ms per search: root step {full['root_step_s'] * 1e3:.0f} ms, "
              f"expand {full['expand_s'] * 1e3:.0f} ms ({full['expand_ms_per_sim']:.1f} ms per simulation), "
              f"tree {full['tree_s'] * 1e3:.0f} ms ({100 * full['tree_s'] / full['search_s']:.1f}% in the tree)")
        print(f"  rotary + sliding window (used): {full['expand_ms_per_sim']:.1f} ms per simulation at any depth; "
              f"rebuilt context (not used): +{full['rebuild_pass_ms']:.1f} ms per expansion past the position "
              f"range ({full['rebuild_pass_ms'] / full['expand_ms_per_sim']:.1f}x an expansion)")
        result["model"] = {"config": vars(model_cfg), "tasks": args.tasks, "horizon": args.horizon, **full,
                           "tree_overhead_pct": 100 * result["tree_overhead"]["search_s"] / full["search_s"]}
    if args.json:
        write_json_atomic(Path(args.json), result)
        print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
