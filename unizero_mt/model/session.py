"""The model side of one batched MCTS: a per-root tree store of latents and K/V on the device.

Token layout of root r's cache row ``[nlayer, 2, S, D]``:
``[0, 2C+1)`` the root step (context steps, then the root's state token at ``2 * length[r]``,
then padding), ``[2C+1, 2C+1+2P)`` the K/V of the path being expanded (gathered per call),
and the last two slots the two new tokens. Node k >= 1 owns two tokens, the action token that
leads into it and its own state token, stored in ``node_kv``; its path lists its ancestors
(depth 1 first) and itself. An expansion therefore runs 2 tokens through the backbone, one
after the other (the child's state token is the dynamics head's output at the action token),
attending over the valid context slots, the parent's path and the new tokens.

Positions follow a full-sequence forward: the root state token is at ``2 * length``, a node at
depth d has its state token at ``2 * (length + d)``. ``max_depth = horizon - 1 - C`` keeps every
position below ``2 * horizon``.
"""
from __future__ import annotations

from typing import TYPE_CHECKING

import torch
from torch import Tensor

from unizero_mt.model.heads import TaskGroups
from unizero_mt.search.interface import NodeEval

if TYPE_CHECKING:
    from unizero_mt.model.world_model import WorldModel


class TreeSession:
    """Implements ``unizero_mt.search.interface.SearchSession`` for a WorldModel.

    ``node_kv`` is ``nlayer * 2 * R * num_nodes * 2 * D`` elements in the cache dtype
    (about 0.5 GB for 12 layers, D=768, 64 roots, 51 nodes in fp32; half under bf16 autocast).
    """

    def __init__(self, model: WorldModel, cache: Tensor, groups: TaskGroups, root_length: Tensor,
                 context_tokens: int, max_depth: int, root_latent: Tensor, num_nodes: int):
        nlayer, _, roots, slots, dim = cache.shape
        device = cache.device
        self.model = model
        self.max_depth = max_depth
        self.cache = cache  # [nlayer, 2, R, S, D]
        self.groups = groups
        self.root_length = root_length  # [R]
        self.context_tokens = context_tokens  # 2C + 1
        self.path_tokens = slots - context_tokens - 2  # 2P
        self.rows = torch.arange(roots, device=device)
        self.key_mask = torch.ones(roots, slots, dtype=torch.bool, device=device)  # [R, S]
        self.key_mask[:, :context_tokens] = (
            torch.arange(context_tokens, device=device) <= 2 * root_length[:, None])
        self.node_kv = torch.zeros(nlayer, 2, roots, num_nodes, 2, dim, device=device, dtype=cache.dtype)
        self.path = torch.zeros(roots, num_nodes, self.path_tokens // 2, dtype=torch.long, device=device)
        self.depth = torch.zeros(roots, num_nodes, dtype=torch.long, device=device)
        self.latents = torch.zeros(roots, num_nodes, dim, device=device)  # [R, N, D]; node 0 = root
        self.latents[:, 0] = root_latent

    @torch.no_grad()
    def expand(self, parent: Tensor, action: Tensor, node: Tensor) -> NodeEval:
        """Evaluate child ``node`` [R] of ``parent`` [R] via ``action`` [R] and store it."""
        m = self.model
        rows = self.rows
        start = self.context_tokens + self.path_tokens  # first of the two new slots
        depth = self.depth[rows, parent]  # [R]
        path = self.path[rows, parent]  # [R, P]
        self.cache[:, :, :, self.context_tokens:start] = self.node_kv[:, :, rows[:, None], path].flatten(3, 4)
        steps = torch.arange(path.shape[1], device=path.device)
        self.key_mask[:, self.context_tokens:start] = (steps < depth[:, None]).repeat_interleave(2, dim=1)

        pos = 2 * (self.root_length + depth) + 1  # [R] position of the action token
        x = m.action_embedding(action) + m.position_embedding(pos)  # [R, D]
        h = m.transformer(x[:, None], self.cache, start, self.key_mask[:, None, :start + 1])  # [R, 1, D]
        next_latent, reward_logits = m.dynamics_head(h[:, 0], self.groups)  # [R, D], [R, bins]

        x = next_latent.to(x.dtype) + m.position_embedding(pos + 1)
        h = m.transformer(x[:, None], self.cache, start + 1, self.key_mask[:, None, :start + 2])
        policy_logits, value_logits = m.decision_head(h[:, 0], self.groups)  # [R, A], [R, bins]

        self.node_kv[:, :, rows, node] = self.cache[:, :, :, start:start + 2]
        self.path[rows, node] = path
        self.path[rows, node, depth] = node
        self.depth[rows, node] = depth + 1
        self.latents[rows, node] = next_latent
        return NodeEval(
            reward=m.support.to_scalar(reward_logits),
            prior_logits=policy_logits,
            value=m.support.to_scalar(value_logits),
        )
