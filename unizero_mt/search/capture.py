"""The recurrent step of a real search replayed from a CUDA graph (``search.cuda_graph``).

A static session (``start_search(static=True)``, ``start_latent_search(static=True)``) makes every
expansion of a search the same kernels on the same tensors: fixed shapes (the whole path width, masks
for the rest), no device reads, and buffers that live as long as the session, which the next search of
the same roots reuses in place. ``CapturedSession`` records one ``expand`` of such a session into a
CUDA graph over persistent inputs (parent, action and node ids, written as device tensors with
``copy_``, never as Python ints) and replays it for every later expansion of every search the session
serves. Capture runs with autocast's weight cache off: a cached bf16 copy made inside the graph
would be the graph's private memory, frozen at capture, while the learner keeps updating the weights.

The tree (selection, backup) stays eager: on an accelerator it reads nothing from the device either
(``interface.host_driven``), so the graph only removes the recurrent step's launches.
"""
from __future__ import annotations

from contextlib import nullcontext

import torch
from torch import Tensor

from unizero_mt.search.interface import NodeEval, SampledNodeEval, SearchSession

WARMUP_CALLS = 2  # eager calls on a side stream before capture: library handles and workspaces


def _autocast_off_cache(device: torch.device):
    """The surrounding autocast with its weight cache disabled (a no-op context without autocast)."""
    if not torch.is_autocast_enabled(device.type):
        return nullcontext()
    return torch.autocast(device.type, dtype=torch.get_autocast_dtype(device.type), cache_enabled=False)


class CapturedSession:
    """A static ``SearchSession`` whose ``expand`` replays one captured CUDA graph.

    The returned evaluation's tensors are the graph's outputs: valid until the next ``expand`` (the search
    consumes each before it expands again)."""

    def __init__(self, session: SearchSession):
        self.session = session
        self.num_nodes = session.num_nodes
        self.graph: torch.cuda.CUDAGraph | None = None
        self.inputs: tuple[Tensor, Tensor, Tensor] | None = None
        self.output: NodeEval | SampledNodeEval | None = None
        self.replays = 0

    def _capture(self, parent: Tensor, action: Tensor, node: Tensor) -> None:
        if parent.device.type != "cuda":
            raise ValueError(f"a CUDA graph needs a CUDA device, the search runs on {parent.device}")
        self.inputs = (parent.clone(), action.clone(), node.clone())
        side = torch.cuda.Stream()
        side.wait_stream(torch.cuda.current_stream())
        with torch.cuda.stream(side), _autocast_off_cache(parent.device):
            for _ in range(WARMUP_CALLS):  # the first expansion itself: rewriting its node is idempotent
                self.session.expand(*self.inputs)
        torch.cuda.current_stream().wait_stream(side)
        graph = torch.cuda.CUDAGraph()
        with torch.cuda.graph(graph), _autocast_off_cache(parent.device):
            self.output = self.session.expand(*self.inputs)
        self.graph = graph

    def expand(self, parent: Tensor, action: Tensor, node: Tensor) -> NodeEval | SampledNodeEval:
        if self.graph is None:
            self._capture(parent, action, node)
        assert self.inputs is not None and self.graph is not None and self.output is not None
        for dst, src in zip(self.inputs, (parent, action, node)):
            dst.copy_(src)
        self.graph.replay()
        self.replays += 1
        return self.output
