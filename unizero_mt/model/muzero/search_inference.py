"""Search-time inference of MuZero w/ SSL: the root step h then f, and the recurrent step g then f.

The search root is the encoding of the current observation alone (the paper's H_infer = 0 for MuZero
w/ SSL): there is no context and no KV cache. The session keeps each tree's latents [R, N, D] on the
model's device; an expansion gathers the parents' latents, runs g and f on the [R] of them at once
and stores the children. It is one more ``search.interface.SearchSession``, for the discrete search
(``NodeEval``) and, for a continuous model, the sampled one (``SampledNodeEval``). Its shapes never
depend on the tree, so every session is static; ``start_latent_search(reuse=...)`` writes the next
search's roots into an earlier session of the same roots, so a CUDA graph of ``expand``
(``search.capture``) stays valid.
"""
from __future__ import annotations

import torch
from torch import Tensor

from unizero_mt.model.heads import TaskGroups
from unizero_mt.model.muzero.model import MuZeroModel
from unizero_mt.search.interface import NodeEval, SampledNodeEval, tree_size


class LatentSession:
    """Implements ``SearchSession`` for a MuZeroModel: latents [R, num_nodes, D], node 0 the root."""

    def __init__(self, model: MuZeroModel, root_latent: Tensor, task_ids: Tensor, groups: TaskGroups,
                 num_nodes: int, static: bool = False):
        self.model = model
        self.num_nodes = num_nodes
        self.static = static
        self.task_ids = task_ids  # [R]
        self.groups = groups  # the heads' packing
        self.in_groups = model.input_groups(task_ids, groups)  # the per-task input adapters' packing
        self.rows = torch.arange(root_latent.shape[0], device=root_latent.device)
        self.latents = root_latent.new_zeros(root_latent.shape[0], num_nodes, root_latent.shape[1])  # [R, N, D]
        self.latents[:, 0] = root_latent

    def fits(self, model: MuZeroModel, task_ids: Tensor, groups: TaskGroups, num_nodes: int, latent: Tensor) -> bool:
        """Whether a search of these roots can reuse this session (same model, packing and sizes)."""
        return (self.static and model is self.model and task_ids is self.task_ids and groups is self.groups
                and num_nodes == self.num_nodes and latent.dtype == self.latents.dtype)

    @torch.no_grad()
    def expand(self, parent: Tensor, action: Tensor, node: Tensor) -> NodeEval | SampledNodeEval:
        """g then f for child ``node`` [R] of ``parent`` [R] via ``action`` ([R] long, or [R, A] float)."""
        m = self.model
        latent, reward_logits = m.recurrent(self.latents[self.rows, parent], action, self.task_ids, self.groups,
                                            self.in_groups)  # [R, D], [R, bins]
        self.latents[self.rows, node] = latent.to(self.latents.dtype)
        policy, value_logits = m.predict(latent, self.task_ids, self.groups)
        return m.expansion_eval(reward_logits, policy, value_logits)


@torch.no_grad()
def start_latent_search(model: MuZeroModel, obs: Tensor, task_ids: Tensor, num_simulations: int,
                        groups: TaskGroups | None = None, *, static: bool = False,
                        reuse: LatentSession | None = None) -> tuple[LatentSession, NodeEval | SampledNodeEval, Tensor]:
    """Root step for R roots: frames uint8 [R, 3, 64, 64] (or padded vectors [R, O]), task_ids [R]. Returns the
    session, the roots' evaluation (reward 0) and the root latents [R, D]. ``static``: a session that a later
    search may ``reuse`` (taken if it ``fits`` these roots)."""
    groups = model.task_groups(task_ids) if groups is None else groups
    z = model.encode(obs, task_ids, model.input_groups(task_ids, groups))  # [R, D]
    policy, value_logits = model.predict(z, task_ids, groups)
    root = model.node_eval(torch.zeros(z.shape[0], device=z.device), policy, value_logits)
    num_nodes = tree_size(num_simulations)
    if reuse is not None and reuse.fits(model, task_ids, groups, num_nodes, z):
        reuse.latents[:, 0] = z
        return reuse, root, z
    return LatentSession(model, z, task_ids, groups, num_nodes, static), root, z
