"""The recurrent step (``TreeSession.expand``) three ways, for ``bench gpu``: eager, replayed from one
captured CUDA graph, and ``torch.compile``d; milliseconds per simulation over the same random tree.

On a GPU the session never reads the device during a search (``search.interface.host_driven``), so
every expansion has the same shapes and touches the same tensors: one graph captured for one
expansion replays any simulation once its parent, action and node ids are copied into the captured
inputs. ``search_ways`` times the real search (root step + MCTS, ms per simulation) the three ways a run
can search: eager (the default), static shapes (``search.static_shapes``) and the CUDA graph
(``search.cuda_graph``), and checks that they choose the same visit counts.
"""
from __future__ import annotations

import time
from contextlib import nullcontext
from dataclasses import replace
from typing import Callable

import torch
from torch import Tensor

from unizero_mt.bench.search import Expansion, random_context, random_tree
from unizero_mt.config import Config
from unizero_mt.model.representation import ObsKind
from unizero_mt.model.sessions import SessionPool, open_search
from unizero_mt.model.unizero.search_inference import TreeSession, start_search
from unizero_mt.precision import uses_bf16
from unizero_mt.profiling import sync
from unizero_mt.run_setup import build_model, legal_actions
from unizero_mt.search.run import search_roots


def _ms_per_call(expand: Callable[[Tensor, Tensor, Tensor], object], tree: list[Expansion],
                 device: torch.device) -> float:
    sync(device)
    start = time.perf_counter()
    for parent, action, node in tree:
        expand(parent, action, node)
    sync(device)
    return 1e3 * (time.perf_counter() - start) / len(tree)


def _graph_replay(session: TreeSession, tree: list[Expansion]) -> Callable[[Tensor, Tensor, Tensor], None]:
    """One expansion captured as a CUDA graph on ``session``'s tensors; the returned call copies its
    ids into the captured inputs and replays it."""
    inputs = [t.clone() for t in tree[0]]
    side = torch.cuda.Stream()
    side.wait_stream(torch.cuda.current_stream())
    with torch.cuda.stream(side):  # warm-up outside the capture: library handles, workspaces
        for _ in range(3):
            session.expand(*inputs)
    torch.cuda.current_stream().wait_stream(side)
    graph = torch.cuda.CUDAGraph()
    with torch.cuda.graph(graph):
        session.expand(*inputs)

    def replay(parent: Tensor, action: Tensor, node: Tensor) -> None:
        for dst, src in zip(inputs, (parent, action, node)):
            dst.copy_(src)
        graph.replay()

    return replay


@torch.no_grad()
def step_ways(cfg: Config, device: torch.device, ways: tuple[str, ...] = ("eager", "cuda_graph", "compile"),
              repeats: int = 3) -> dict[str, float]:
    """ms per expansion for the run's roots (tasks x envs) and simulations, each way the device allows
    (``cuda_graph`` needs CUDA); the best of ``repeats`` passes over the tree, and the compile's
    first-call seconds."""
    legal = legal_actions(cfg, device)
    model = build_model(cfg, legal).eval()
    if model.continuous:
        raise ValueError("step_ways times the discrete-action search step; pick an Atari or MinAtar suite")
    roots = legal.shape[0] * cfg.env.num_envs
    sims = cfg.search.num_simulations
    tasks = torch.arange(roots, device=device) % legal.shape[0]
    high = 256 if model.obs.kind is ObsKind.frames else 2  # frames, or MinAtar's 0/1 planes
    frames = torch.randint(0, high, (roots, *model.obs_shape), dtype=torch.uint8, device=device)
    context = random_context(cfg.model, roots, legal.shape[1], cfg.search.infer_context, device)
    tree = random_tree(roots, sims, legal.shape[1], device)
    bf16 = uses_bf16(device, cfg.train.precision)
    # A capture needs autocast's weight cache off; the eager search runs the same casts with it on.
    amp = torch.autocast(device.type, dtype=torch.bfloat16, cache_enabled=False) if bf16 else nullcontext()
    numbers: dict[str, float] = {"step_roots": roots, "step_sims": sims}
    with amp:
        for way in ways:
            if way == "cuda_graph" and device.type != "cuda":
                continue
            session, _, _ = start_search(model, frames, tasks, context, sims)
            if way == "eager":
                expand = session.expand
            elif way == "cuda_graph":
                expand = _graph_replay(session, tree)
            elif way == "compile":
                expand = torch.compile(session.expand, dynamic=False)
                sync(device)
                start = time.perf_counter()
                expand(*tree[0])
                sync(device)
                numbers["step_compile_first_call_s"] = time.perf_counter() - start
            else:
                raise ValueError(f"unknown way {way!r}: eager, cuda_graph or compile")
            numbers[f"step_{way}_ms"] = min(_ms_per_call(expand, tree, device) for _ in range(repeats))
    for way in ways:
        if way != "eager" and f"step_{way}_ms" in numbers and "step_eager_ms" in numbers:
            numbers[f"step_{way}_speedup"] = numbers["step_eager_ms"] / numbers[f"step_{way}_ms"]
    return numbers


SEARCH_WAYS = ("eager", "static", "graph")


@torch.no_grad()
def search_ways(cfg: Config, device: torch.device, ways: tuple[str, ...] = SEARCH_WAYS, searches: int = 5,
                repeats: int = 3) -> dict[str, float]:
    """ms per simulation of whole searches (root step + MCTS over the run's roots: tasks x envs, its simulations)
    eager, static-shape and CUDA-graph (``graph`` needs CUDA), the best of ``repeats`` passes of ``searches``
    searches of the same roots, and whether each way's visit counts equal the eager way's."""
    legal = legal_actions(cfg, device)
    model = build_model(cfg, legal).eval()
    roots = legal.shape[0] * cfg.env.num_envs
    sims = cfg.search.num_simulations
    tasks = torch.arange(roots, device=device) % legal.shape[0]
    groups = model.task_groups(tasks)
    high = 256 if model.obs.kind is ObsKind.frames else 2
    frames = torch.randint(0, high, (roots, *model.obs_shape), dtype=torch.uint8, device=device)
    context = random_context(cfg.model, roots, legal.shape[1], cfg.search.infer_context, device)
    bf16 = uses_bf16(device, cfg.train.precision)
    amp = torch.autocast(device.type, dtype=torch.bfloat16) if bf16 else nullcontext()
    numbers: dict[str, float] = {"search_roots": roots, "search_sims": sims}
    visits = {}
    with amp:
        for way in ways:
            if way == "graph" and device.type != "cuda":
                continue
            pool = None if way == "eager" else SessionPool(replace(cfg.search, static_shapes=True,
                                                                   cuda_graph=way == "graph"))
            opener = open_search if pool is None else pool.open

            def search(seed: int):
                session, root, _ = opener(model, frames, tasks, context, sims, groups)
                return search_roots(session, root, legal[tasks], cfg.search, add_noise=True, greedy=False,
                                    generator=torch.Generator().manual_seed(seed),
                                    on_host=None if pool is None else False)

            visits[way] = search(0).visit_counts  # warms up (and captures the graph)
            best = float("inf")
            for _ in range(repeats):
                sync(device)
                start = time.perf_counter()
                for i in range(searches):
                    search(i)
                sync(device)
                best = min(best, time.perf_counter() - start)
            numbers[f"search_{way}_ms_per_sim"] = 1e3 * best / searches / sims
            numbers[f"search_{way}_same_visits"] = float(torch.equal(visits[way], visits["eager"]))
    for way in ways:
        if way != "eager" and f"search_{way}_ms_per_sim" in numbers:
            numbers[f"search_{way}_speedup"] = numbers["search_eager_ms_per_sim"] / numbers[f"search_{way}_ms_per_sim"]
    return numbers
