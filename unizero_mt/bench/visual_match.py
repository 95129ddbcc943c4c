"""The cost of VisualMatch's long context: one update and one search against the window H.

    python -m unizero_mt.bench visual_match [--horizons 17 36 76 116] [--updates N] [--searches N]
        [--json OUT] [-- hydra overrides]

For each H it composes ``+experiment=visual_match env.memory_length=H-16`` (H = memory_length + 16,
the search context H - 1 steps), fills a replay with random-action VisualMatch episodes and times:

* an update: ``task_batch_size`` windows of H + td_steps rows, the target pass and forward+backward;
* a search: the root step of ``env.num_envs`` roots over a full context of H - 1 steps and
  ``search.num_simulations`` expansions of the real model (each attends over context + path);

and prints the bytes the search allocates per call (the root cache and the tree's node K/V), which
grow with H and with H + simulations respectively. Busy time (CPU time) is printed beside wall time:
on a shared machine it is the steadier figure. Ratios are against the first H.
"""
from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from unizero_mt.bench.common import add_common_args, machine_line, report, setup, wall_and_busy_seconds
from unizero_mt.config import Config
from unizero_mt.data.replay import TaskReplay, sample_balanced
from unizero_mt.learn.learner import Learner
from unizero_mt.model.context import ContextWindow
from unizero_mt.model.search_inference import start_search
from unizero_mt.run_setup import build_model, legal_actions
from unizero_mt.search.mcts import run_search
from unizero_mt.tasks.visual_match import NUM_ACTIONS, OBS_SHAPE, VisualMatchEnvs


def filled_replay(cfg: Config, episodes_per_slot: int, seed: int) -> TaskReplay:
    """A replay of random-action episodes (real views, rewards and episode ends), uniform policy targets."""
    n = cfg.env.num_envs
    envs = VisualMatchEnvs(n, cfg.env.memory_length, seed=seed)
    rows = episodes_per_slot * (envs.max_steps + 1)
    replay = TaskReplay(rows * n, n, NUM_ACTIONS, 0, OBS_SHAPE)
    rng = np.random.default_rng(seed)
    obs = envs.reset()
    policy = np.full((n, NUM_ACTIONS), 1 / NUM_ACTIONS, np.float32)
    while replay.written.min() < rows - envs.max_steps - 1:
        actions = rng.integers(0, NUM_ACTIONS, n)
        out = envs.step(actions)
        replay.add_step(obs, actions, out.train_reward, out.reward, out.terminal, policy, np.zeros(n, np.float32),
                        out.episode_end, out.final_obs)
        obs = out.obs
    return replay


def measure(cfg: Config, device: torch.device, updates: int, searches: int) -> dict[str, float]:
    legal = legal_actions(cfg, device)
    torch.manual_seed(cfg.train.seed)
    model = build_model(cfg, legal)
    learner = Learner(model, cfg, legal)
    replay = filled_replay(cfg, 4, cfg.train.seed)
    window = cfg.train.horizon + cfg.train.td_steps
    rng = np.random.default_rng(0)
    learner.update(sample_balanced([replay], cfg.train.task_batch_size, window, rng))  # warm-up
    update_wall, update_busy = wall_and_busy_seconds(
        lambda: learner.update(sample_balanced([replay], cfg.train.task_batch_size, window, rng)), updates, device)

    model.eval()
    roots = cfg.env.num_envs
    c = cfg.search.infer_context
    context = ContextWindow(roots, c, model.latent_dim, device)
    g = torch.Generator().manual_seed(0)
    slots = torch.arange(roots, device=device)
    views = torch.from_numpy(VisualMatchEnvs(roots, cfg.env.memory_length, seed=1).reset()).to(device)
    task_ids = torch.zeros(roots, dtype=torch.long, device=device)
    with torch.no_grad():
        for _ in range(c):  # a full context of real latents and random actions
            context.push(slots, model.encode(views), torch.randint(0, NUM_ACTIONS, (roots,), generator=g).to(device))
    search_legal = legal[task_ids]
    sizes: dict[str, float] = {}

    def search() -> None:
        session, root, _ = start_search(model, views, task_ids, context.gather(slots), cfg.search.num_simulations)
        run_search(session, root, search_legal, cfg.search, add_noise=True, greedy=False, generator=g)
        sizes["root_cache_mb"] = session.cache.numel() * session.cache.element_size() / 2**20
        sizes["node_kv_mb"] = session.node_kv.numel() * session.node_kv.element_size() / 2**20

    with torch.no_grad():
        search()
        root_wall, _ = wall_and_busy_seconds(
            lambda: start_search(model, views, task_ids, context.gather(slots), cfg.search.num_simulations),
            searches, device)
        search_wall, search_busy = wall_and_busy_seconds(search, searches, device)
    return {"update_s": update_wall / updates, "update_busy_s": update_busy / updates,
            "search_s": search_wall / searches, "search_busy_s": search_busy / searches,
            "root_step_s": root_wall / searches, **sizes}


def main() -> None:
    from unizero_mt.hydra_app import compose

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_common_args(parser)
    parser.add_argument("--horizons", type=int, nargs="+", default=[17, 36, 76, 116],
                        help="training windows H = memory_length + 16 (each >= 16)")
    parser.add_argument("--updates", type=int, default=5)
    parser.add_argument("--searches", type=int, default=3)
    parser.add_argument("overrides", nargs="*", help="hydra overrides (after --), on top of +experiment=visual_match")
    args = parser.parse_args()
    if min(args.horizons) < 16:
        raise SystemExit(f"--horizons: each H = memory_length + 16 is at least 16, got {min(args.horizons)}")
    device = setup(args)
    print(f"visual_match bench on {device} ({machine_line(device)})", flush=True)
    numbers: dict[str, float] = {}
    first: dict[str, float] = {}
    print(f"  {'H':>4} {'update s':>9} {'busy':>7} {'search s':>9} {'busy':>7} {'root s':>7} "
          f"{'cache MB':>9} {'node_kv MB':>10}   ratios to H={args.horizons[0]} (update, search)")
    for h in args.horizons:
        cfg = compose(["+experiment=visual_match", f"env.memory_length={h - 16}", *args.overrides,
                       f"train.device={device}"])
        start = time.perf_counter()
        m = measure(cfg, device, args.updates, args.searches)
        first = first or m
        print(f"  {h:4d} {m['update_s']:9.3f} {m['update_busy_s']:7.3f} {m['search_s']:9.3f} {m['search_busy_s']:7.3f} "
              f"{m['root_step_s']:7.4f} {m['root_cache_mb']:9.3f} {m['node_kv_mb']:10.3f}   "
              f"{m['update_busy_s'] / first['update_busy_s']:.2f}x, {m['search_busy_s'] / first['search_busy_s']:.2f}x"
              f"   ({time.perf_counter() - start:.0f} s)", flush=True)
        numbers.update({f"H{h}_{k}": v for k, v in m.items()})
    cfg0 = compose(["+experiment=visual_match", *args.overrides])
    config = {"horizons": args.horizons, "overrides": args.overrides, "batch": cfg0.train.task_batch_size,
              "roots": cfg0.env.num_envs, "simulations": cfg0.search.num_simulations}
    report("visual_match", config, numbers, args, device)


if __name__ == "__main__":
    main()
