"""Which search session a world model opens: the root step of either model, behind one call."""
from __future__ import annotations

from torch import Tensor, nn

from unizero_mt.model.context import Context
from unizero_mt.model.heads import TaskGroups
from unizero_mt.model.muzero.model import MuZeroModel
from unizero_mt.model.muzero.search_inference import start_latent_search
from unizero_mt.model.unizero.search_inference import start_search
from unizero_mt.search.interface import NodeEval, SampledNodeEval, SearchSession


def open_search(model: nn.Module, obs: Tensor, task_ids: Tensor, context: Context, num_simulations: int,
                groups: TaskGroups | None = None) -> tuple[SearchSession, NodeEval | SampledNodeEval, Tensor]:
    """The root step of R roots and the session for ``num_simulations``: (session, root evaluation, root latents
    [R, D]). UniZero's roots attend to ``context``; MuZero's roots are their observation alone (its context is
    empty, ``search.infer_context`` = 0)."""
    if isinstance(model, MuZeroModel):
        return start_latent_search(model, obs, task_ids, num_simulations, groups)
    return start_search(model, obs, task_ids, context, num_simulations, groups)  # type: ignore[arg-type]
