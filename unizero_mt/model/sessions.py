"""Which search session a world model opens: the root step of either model, behind one call.

``open_search`` opens a fresh session per search (the default, eager way). ``SessionPool`` is the
static-shape way (``search.static_shapes``) and the CUDA-graph way (``search.cuda_graph``) of one
actor: it keeps one static session per roots' packing and reuses it, search after search, so the
buffers an expansion reads stay where a captured graph (``search.capture``) expects them.
"""
from __future__ import annotations

from torch import Tensor, nn

from unizero_mt.config import SearchConfig
from unizero_mt.model.context import Context
from unizero_mt.model.heads import TaskGroups
from unizero_mt.model.muzero.model import MuZeroModel
from unizero_mt.model.muzero.search_inference import start_latent_search
from unizero_mt.model.unizero.search_inference import start_search
from unizero_mt.search.capture import CapturedSession
from unizero_mt.search.interface import NodeEval, SampledNodeEval, SearchSession

Opened = tuple[SearchSession, NodeEval | SampledNodeEval, Tensor]


def open_search(model: nn.Module, obs: Tensor, task_ids: Tensor, context: Context, num_simulations: int,
                groups: TaskGroups | None = None, *, static: bool = False, reuse: SearchSession | None = None) -> Opened:
    """The root step of R roots and the session for ``num_simulations``: (session, root evaluation, root latents
    [R, D]). UniZero's roots attend to ``context``; MuZero's roots are their observation alone (its context is
    empty, ``search.infer_context`` = 0). ``static``/``reuse``: as in ``start_search``."""
    if isinstance(model, MuZeroModel):
        return start_latent_search(model, obs, task_ids, num_simulations, groups, static=static,
                                   reuse=reuse)  # type: ignore[arg-type]
    return start_search(model, obs, task_ids, context, num_simulations, groups, static=static,  # type: ignore[arg-type]
                        reuse=reuse)  # type: ignore[arg-type]


def static_search(cfg: SearchConfig) -> bool:
    """Whether the search runs the static-shape way (``search.cuda_graph`` implies it)."""
    return cfg.static_shapes or cfg.cuda_graph


class SessionPool:
    """The static sessions of one actor (fixed task ids and packing), and their CUDA graphs on a GPU.

    ``search.cuda_graph`` off a CUDA device searches the static-shape way without a graph."""

    def __init__(self, cfg: SearchConfig):
        self.graphs = cfg.cuda_graph
        self.session: SearchSession | None = None
        self.captured: CapturedSession | None = None

    def open(self, model: nn.Module, obs: Tensor, task_ids: Tensor, context: Context, num_simulations: int,
             groups: TaskGroups | None = None) -> Opened:
        session, root, latents = open_search(model, obs, task_ids, context, num_simulations, groups, static=True,
                                             reuse=self.session)
        if session is not self.session:  # a new packing or size: its graph is captured at its first expansion
            self.session = session
            self.captured = CapturedSession(session) if self.graphs and obs.device.type == "cuda" else None
        return (self.captured or session), root, latents
