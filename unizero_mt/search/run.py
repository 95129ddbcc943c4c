"""The one entry point of the search for collection, reanalyze and evaluation: discrete or sampled, by the roots.

A session whose roots come as ``NodeEval`` (prior logits) is searched by ``mcts.run_search`` over the
legal actions; one whose roots come as ``SampledNodeEval`` (a proposal over action vectors) by
``sampled.run_sampled_search``. Which world model made the session does not matter.
"""
from __future__ import annotations

import torch
from torch import Tensor

from unizero_mt.config import SearchConfig
from unizero_mt.search.interface import NodeEval, SampledNodeEval, SearchSession
from unizero_mt.search.mcts import SearchOutput, run_search
from unizero_mt.search.sampled import SampledSearchOutput, run_sampled_search

AnySearchOutput = SearchOutput | SampledSearchOutput


def search_roots(session: SearchSession, root: NodeEval | SampledNodeEval, legal: Tensor, cfg: SearchConfig, *,
                 add_noise: bool, greedy: bool, generator: torch.Generator | None = None,
                 on_host: bool | None = None) -> AnySearchOutput:
    """``cfg.num_simulations`` simulations from every root; ``legal`` [R, A] applies to discrete actions only.
    ``on_host``: the CPU way or the accelerator way (default: ``interface.host_driven``; a static session's
    search takes the accelerator way, which reads nothing from the device)."""
    if isinstance(root, NodeEval):
        return run_search(session, root, legal, cfg, add_noise=add_noise, greedy=greedy, generator=generator,
                          on_host=on_host)
    return run_sampled_search(session, root, cfg, add_noise=add_noise, greedy=greedy,  # type: ignore[arg-type]
                              generator=generator, on_host=on_host)
