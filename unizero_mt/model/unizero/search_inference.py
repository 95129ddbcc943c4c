"""Search-time inference of the world model: the root step and the recurrent step of a batched MCTS.

``start_search`` runs the root step for every root and returns a ``TreeSession``, the per-root
tree store of latents and K/V on the model's device; ``TreeSession.expand`` is the recurrent step,
one call per simulation for the whole batch.

Token layout of root r's cache row ``[nlayer, 2, S, D]``:
``[0, 2C+1)`` the root step (context steps, then the root's state token at ``2 * length[r]``,
then padding), ``[2C+1, 2C+1+2P)`` the K/V of the last P = H nodes of the path being expanded
(gathered per call), and the last two slots the two new tokens. Node k >= 1 owns two tokens, the
action token that leads into it and its own state token, stored in ``node_kv``. An expansion runs
these 2 tokens through the backbone, one after the other (the child's state token is the dynamics
head's output at the action token).

Positions and exactness: the root's state token is at position ``2 * length``; a node at depth d
has its action token at ``2 * (length + d) - 1`` and its state token at ``2 * (length + d)``. A
token attends to the valid tokens of its own path in its step window (its own and the H - 1
previous time steps, ``transformer.in_window``), exactly what ``WorldModel.forward_latents``
gives for the sequence context, root, path (a full forward with the model's sliding window).
With rotary positions the cached keys stay valid at any depth, so a search can go as deep as it
has simulations, and no token sees more, or farther, than the last token of a training sequence.
The P = H last nodes of a path cover the whole window.

Which nodes those are: ``tail[r, n]`` is a ring of node n's last P path nodes (itself included),
the node at depth e in slot ``(e - 1) % P``; attention does not depend on the order of its keys.
On a CPU, where reading a number from the device is free, an expansion gathers only the ring
slots some parent fills (the deepest parent's depth, up to P): copying the path's K/V is a large
share of a CPU expansion at paper size, and shallow trees need little of it.

Static shapes (``static=True``, the way ``search.static_shapes`` and ``search.cuda_graph`` search): every
expansion gathers all P ring slots (unfilled ones are masked), so all expansions have the same shapes
and read nothing from the device; and a session can be reused by the next search of the same roots
(``start_search(reuse=...)``): the root step writes into its cache and buffers in place, so a CUDA
graph captured over one expansion (``search.capture``) stays valid for every later search.

Continuous-action models (``WorldModel.continuous``): roots are padded observation vectors [R, O],
context actions and edge actions padded action vectors [.., A], and the root and every expansion
return a ``SampledNodeEval`` (the Gaussian proposal) for ``unizero_mt.search.sampled``.
"""
from __future__ import annotations

import torch
from torch import Tensor

from unizero_mt.model.context import Context
from unizero_mt.model.heads import TaskGroups
from unizero_mt.model.unizero.transformer import Rotary, in_window
from unizero_mt.model.unizero.world_model import WorldModel
from unizero_mt.search import interface
from unizero_mt.search.interface import NodeEval, SampledNodeEval, tree_size

_FAR = -(2 ** 40)  # position of a key that is never attended (padding, or no node at that depth yet)


def _compute_dtype(model: WorldModel, device: torch.device) -> torch.dtype:
    if torch.is_autocast_enabled(device.type):
        return torch.get_autocast_dtype(device.type)
    return next(model.transformer.parameters()).dtype


@torch.no_grad()
def start_search(model: WorldModel, frames: Tensor, task_ids: Tensor, context: Context, num_simulations: int,
                 groups: TaskGroups | None = None, *, static: bool = False,
                 reuse: TreeSession | None = None) -> tuple[TreeSession, NodeEval | SampledNodeEval, Tensor]:
    """Root step for R roots of any mix of tasks, and the tree store for ``num_simulations``.

    frames uint8 [R, 3, 64, 64] (or padded observation vectors [R, O] for a continuous model), task_ids long
    [R], context of C steps per root. Each root attends
    over its last ``length`` context steps at positions 0..2*length, exactly as a full-sequence
    forward over them. ``groups``: ``model.task_groups(task_ids)``, if already built. Returns the
    session, the root's NodeEval (a SampledNodeEval for a continuous model; reward 0) and the root latents [R, D].
    ``static``: the fixed-shape session (module docstring). ``reuse``: an earlier static session, taken if it
    ``fits`` these roots (its buffers are rewritten in place), else a new one is made.
    """
    roots, capacity = context.actions.shape[:2]
    context_tokens = 2 * capacity + 1
    window_steps = model.transformer.window_steps
    if capacity + 1 > window_steps:
        raise ValueError(f"a context of {capacity} steps and the root exceed the attention window of "
                         f"{window_steps} steps")
    groups = model.task_groups(task_ids) if groups is None else groups
    in_groups = model.input_groups(task_ids, groups)  # the per-task adapters' packing (continuous models)
    z = model.encode(frames, task_ids, in_groups)  # [R, D]
    rows = torch.arange(roots, device=z.device)
    tokens = torch.cat([model._interleave(context.latents.to(z.dtype), context.actions, task_ids, in_groups),
                        torch.zeros_like(z)[:, None]], dim=1)  # [R, 2C+1, D]
    tokens[rows, 2 * context.length] = z
    path_nodes = window_steps
    num_nodes = tree_size(num_simulations)
    dtype = _compute_dtype(model, z.device)
    if reuse is not None and reuse.fits(model, task_ids, groups, context_tokens, num_nodes, dtype):
        cache = reuse.cache
    else:
        reuse = None
        cache = model.transformer.new_cache(roots, context_tokens + 2 * path_nodes + 2, z.device, dtype)
    positions = torch.arange(context_tokens, device=z.device)
    h = model.transformer(tokens, positions, cache)  # [R, 2C+1, D], causal; right padding is never attended
    policy, value_logits = model.decide(h[rows, 2 * context.length], task_ids, groups)
    root = model.node_eval(torch.zeros(roots, device=z.device), policy, value_logits)
    if reuse is not None:
        reuse.begin(context.length, z)
        return reuse, root, z
    session = TreeSession(model, cache, groups, context_tokens, path_nodes, num_nodes, task_ids, in_groups, static)
    session.begin(context.length, z)
    return session, root, z


class TreeSession:
    """Implements ``unizero_mt.search.interface.SearchSession`` for a WorldModel.

    ``node_kv`` is ``nlayer * 2 * R * num_nodes * 2 * D`` elements in the cache dtype
    (about 0.5 GB for 12 layers, D=768, 64 roots, 51 nodes in fp32; half under bf16 autocast).
    Every tensor an expansion reads lives as long as the session (``begin`` rewrites the per-search
    ones in place), which a captured graph of ``expand`` needs.
    """

    def __init__(self, model: WorldModel, cache: Tensor, groups: TaskGroups, context_tokens: int, path_nodes: int,
                 num_nodes: int, task_ids: Tensor, in_groups: TaskGroups, static: bool = False):
        nlayer, _, roots, _, dim = cache.shape
        device = cache.device
        self.model = model
        self.num_nodes = num_nodes
        self.cache = cache  # [nlayer, 2, R, S, D]
        self.groups = groups  # the heads' packing
        self.task_ids = task_ids  # [R]
        self.in_groups = in_groups  # the per-task input adapters' packing
        self.context_tokens = context_tokens  # 2C + 1
        self.path_nodes = path_nodes  # P
        self.window_steps = model.transformer.window_steps
        self.static = static
        self.read_depth = interface.host_driven(device) and not static
        self.rows = torch.arange(roots, device=device)
        self.ring = torch.arange(path_nodes, device=device)  # [P]
        self.node_kv = torch.zeros(nlayer, 2, roots, num_nodes, 2, dim, device=device, dtype=cache.dtype)
        self.tail = torch.zeros(roots, num_nodes, path_nodes, dtype=torch.long, device=device)  # [R, N, P]
        self.depth = torch.zeros(roots, num_nodes, dtype=torch.long, device=device)  # [R, N]
        self.latents = torch.zeros(roots, num_nodes, dim, device=device)  # [R, N, D]; node 0 = root
        # Per parent depth 0..N-1, written by ``begin``: the key mask of the context and ring slots for the
        # new action token [R, N, S - 2] and for the new state token, additive (0 or -inf, what attention turns
        # a boolean mask into, made once here and not at every layer); the action token's position [R, N].
        keys = context_tokens + 2 * path_nodes
        mask_dtype = cache.dtype  # attention takes an additive mask in the query dtype
        self.action_mask = torch.zeros(roots, num_nodes, keys, dtype=mask_dtype, device=device)
        self.state_mask = torch.zeros_like(self.action_mask)
        self.action_pos = torch.zeros(roots, num_nodes, dtype=torch.long, device=device)
        self.new = torch.zeros(roots, 2, dtype=mask_dtype, device=device)  # the two new tokens: always attended
        # Rotary angles of every position a search reaches: 2 (C + N) + 2 > the deepest state token.
        self.rope = Rotary.at(torch.arange(context_tokens + 2 * num_nodes + 1, device=device),
                              model.transformer.head_dim)

    def fits(self, model: WorldModel, task_ids: Tensor, groups: TaskGroups, context_tokens: int, num_nodes: int,
             dtype: torch.dtype) -> bool:
        """Whether a search of these roots can reuse this session (same model, packing and sizes)."""
        return (self.static and model is self.model and task_ids is self.task_ids and groups is self.groups
                and context_tokens == self.context_tokens and num_nodes == self.num_nodes
                and dtype == self.cache.dtype)

    def begin(self, root_length: Tensor, root_latent: Tensor) -> None:
        """A new search: the roots' context lengths [R] and latents [R, D] (the cache holds their root step)."""
        self.latents[:, 0] = root_latent
        depth = torch.arange(self.num_nodes, device=root_length.device)  # [N] parent depths
        p = self.path_nodes
        slots = torch.arange(self.context_tokens, device=root_length.device)
        context_pos = torch.where(slots <= 2 * root_length[:, None], slots, _FAR)  # [R, 2C+1]
        node_depth = depth[:, None] - torch.remainder(depth[:, None] - 1 - self.ring, p)  # [N, P]
        state = 2 * (root_length[:, None, None] + node_depth)  # [R, N, P]
        path_pos = torch.stack([state - 1, state], dim=3).flatten(2)  # [R, N, 2P]: action, state token per node
        path_pos = torch.where((node_depth >= 1).repeat_interleave(2, dim=1), path_pos, _FAR)
        keys = torch.cat([context_pos[:, None].expand(-1, self.num_nodes, -1), path_pos], dim=2)  # [R, N, S-2]
        pos = 2 * (root_length[:, None] + depth) + 1  # [R, N]
        self.action_pos.copy_(pos)
        for table, query in ((self.action_mask, pos), (self.state_mask, pos + 1)):
            table.copy_(torch.zeros_like(table).masked_fill(~in_window(query[..., None], keys, self.window_steps),
                                                            -torch.inf))

    @torch.no_grad()
    def expand(self, parent: Tensor, action: Tensor, node: Tensor) -> NodeEval | SampledNodeEval:
        """Evaluate child ``node`` [R] of ``parent`` [R] via ``action`` ([R] long, or [R, A] float for a
        continuous model) and store it."""
        m = self.model
        rows = self.rows
        depth = self.depth[rows, parent]  # [R]
        tail = self.tail[rows, parent]  # [R, P]
        used = min(self.path_nodes, int(depth.max())) if self.read_depth else self.path_nodes  # ring slots
        start = self.context_tokens + 2 * used  # first of the two new slots
        self.cache[:, :, :, self.context_tokens:start] = self.node_kv[:, :, rows[:, None], tail[:, :used]].flatten(3, 4)
        pos = self.action_pos[rows, depth]  # [R] position of the action token
        rope = self.rope.take(torch.stack([pos, pos + 1], dim=1))  # [R, 2]: the action and the state token

        x = m.embed_actions(action, self.task_ids, self.in_groups).float()  # [R, D] fp32 residual, as in training
        mask = torch.cat([self.action_mask[rows, depth, :start], self.new[:, :1]], dim=1)  # [R, start + 1]
        h = m.transformer(x[:, None], pos[:, None], self.cache, start, mask[:, None], rope.token(0))  # [R, 1, D]
        next_latent, reward_logits = m.dynamics_head(h[:, 0], self.groups)  # [R, D], [R, bins]

        mask = torch.cat([self.state_mask[rows, depth, :start], self.new], dim=1)  # [R, start + 2]
        h = m.transformer(next_latent.to(x.dtype)[:, None], (pos + 1)[:, None], self.cache, start + 1,
                          mask[:, None], rope.token(1))
        policy, value_logits = m.decide(h[:, 0], self.task_ids, self.groups)  # [R, A] or a Gaussian, [R, bins]

        self.node_kv[:, :, rows, node] = self.cache[:, :, :, start:start + 2]
        self.tail[rows, node] = tail.scatter(1, torch.remainder(depth, self.path_nodes)[:, None], node[:, None])
        self.depth[rows, node] = depth + 1
        self.latents[rows, node] = next_latent
        return m.expansion_eval(reward_logits, policy, value_logits)
