"""One batched MuZero-style MCTS over every root of every task (UniZero section 3.3, appendix B.1.1).

Each simulation descends all trees at once (``tree.select``), makes exactly one
``session.expand`` call for the whole batch, and backs up all paths at once. No Python loop runs
over roots.

Where the tree lives: on the model's device, as torch tensors. Latents and KV never leave the model
and nothing crosses to the host per simulation on an accelerator: the selection loop runs a fixed
min(k, max_depth) depth steps at simulation k, masked per root, so no step waits on the device,
and PUCT scores every node once per simulation so that each depth step is one gather (115 kernel
launches per simulation instead of 188 at 64 roots x 18 actions). On a CPU, where reading a
number costs nothing and arithmetic dominates, the exact tree depth is read once per simulation
to skip depth steps no root needs, and only the path's nodes are scored (``host_driven``).
Measured on one CPU thread (64 roots x 18 actions x 50 simulations, depth cap 5): this tree costs
about 0.68 ms per simulation, about 1% of a full search with the nlayer-2 world model (about
3.3 s); the same algorithm in numpy on the host costs about 0.4 ms. That saving is too small to
matter on a CPU, and on an accelerator a host tree would pull every evaluation (reward, value,
A logits per root) to the host and push node ids back each simulation, a device sync per
simulation that also stops the model's kernels from queueing ahead.

Depth cap: a simulation that reaches an expanded node at ``session.max_depth`` creates no node
and backs up that node's stored value again. ``expand`` is still called once per simulation for
the whole batch: such roots are sent a dummy (parent 0, the root's first legal action), whose
result is stored under node id ``k`` by the model and never linked into their tree. So node ``k``
is always simulation ``k``'s, and ``expand`` never sees a parent at ``max_depth``.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from unizero_mt.config import SearchConfig
from unizero_mt.search.interface import NodeEval, SearchSession
from unizero_mt.search.tree import add_node, backup, init_tree, masked_softmax, root_children, select


@dataclass
class SearchOutput:
    action: Tensor  # [R] long, chosen action
    policy: Tensor  # [R, A] float, normalized root visit counts (the improved policy target pi)
    visit_counts: Tensor  # [R, A] long
    root_value: Tensor  # [R] float, visit-weighted mean of the values backed up into the root
    q_values: Tensor  # [R, A] float, root Q (unnormalized), 0 for unvisited actions


def _uniform(shape: tuple[int, ...], generator: torch.Generator | None, device: torch.device) -> Tensor:
    """Uniforms drawn on the generator's device (CPU by default), so a seed gives the same draw on any device."""
    src = generator.device if generator is not None else torch.device("cpu")
    return torch.rand(shape, generator=generator, device=src, dtype=torch.float64).to(device)


def dirichlet_noise(legal: Tensor, alpha: float, generator: torch.Generator | None) -> Tensor:
    """Dirichlet(alpha) over each row's legal actions [R, A]; 0 on illegal actions."""
    src = generator.device if generator is not None else torch.device("cpu")
    conc = torch.full(legal.shape, alpha, dtype=torch.float64, device=src)
    gamma = torch._standard_gamma(conc, generator=generator).to(legal.device) * legal
    return gamma / gamma.sum(dim=1, keepdim=True).clamp(min=torch.finfo(torch.float64).tiny)


def choose_action(visits: Tensor, prior: Tensor, temperature: float, greedy: bool,
                  generator: torch.Generator | None) -> Tensor:
    """Action [R] from root visit counts [R, A].

    greedy: most visited; ties go to the higher (searched, i.e. noised if noise was on) prior,
    then the lower index. Otherwise a sample from N^(1/temperature), by Gumbel-max on
    log(N) / temperature so that a tiny temperature is an argmax without overflow.
    """
    if greedy:
        most = visits.max(dim=1, keepdim=True).values
        return prior.masked_fill(visits < most, -1.0).argmax(dim=1)
    logits = torch.log(visits.double()) / temperature  # -inf where unvisited
    gumbel = -torch.log(-torch.log(_uniform(tuple(visits.shape), generator, visits.device)))
    return (logits + gumbel).argmax(dim=1)


def host_driven(device: torch.device) -> bool:
    """How a search runs on ``device``; both ways give the same search.

    On a CPU (True) reading a number costs nothing and arithmetic dominates: the tree depth is
    read each simulation and PUCT scores only the nodes on the path. Elsewhere (False) nothing
    waits on the device and PUCT scores every node once per simulation, which needs about a
    third of the kernel launches (``python -m unizero_mt.bench search`` counts them).
    """
    return device.type == "cpu"


def _num_steps(tree_depth: int | None, k: int, max_depth: int) -> int:
    """Depth steps for simulation k: the tree is at most k - 1 deep before it."""
    bound = k if tree_depth is None else tree_depth + 1
    return min(bound, max_depth)


def run_search(session: SearchSession, root: NodeEval, legal: Tensor, cfg: SearchConfig, *,
               add_noise: bool, greedy: bool, generator: torch.Generator | None = None,
               on_host: bool | None = None) -> SearchOutput:
    """Run ``cfg.num_simulations`` simulations from every root; results on root.prior_logits.device.

    root: the model's evaluation of the roots (its ``reward`` is ignored); legal [R, A] bool, at
    least one legal action per root, applied at every node. Statistics are kept in float64 when
    the model gives float64 values, else float32. Deterministic given ``generator``; with noise
    off and greedy action choice a root's result does not depend on the other roots in the batch.
    ``on_host``: run the CPU way or the accelerator way (default: ``host_driven(device)``).
    """
    device = root.prior_logits.device
    dtype = torch.promote_types(root.value.dtype, torch.float32)
    legal = legal.to(device=device, dtype=torch.bool)
    max_depth = int(session.max_depth)
    if max_depth < 1:
        raise ValueError(f"session.max_depth must be >= 1 for a search, got {max_depth}")
    if not bool(legal.any(dim=1).all()):
        raise ValueError("every root needs at least one legal action")
    r = legal.shape[0]

    prior = masked_softmax(root.prior_logits.to(dtype), legal)  # [R, A]
    if add_noise:
        noise = dirichlet_noise(legal, cfg.dirichlet_alpha, generator).to(dtype)
        prior = (1.0 - cfg.noise_weight) * prior + cfg.noise_weight * noise
    tree = init_tree(prior, root.value.to(dtype), legal, cfg.num_simulations + 1)
    rows = torch.arange(r, device=device)
    dummy_slot = legal.to(torch.int8).argmax(dim=1)  # [R] first legal slot of the root
    on_host = host_driven(device) if on_host is None else on_host
    tree_depth = 0 if on_host else None

    for k in range(1, cfg.num_simulations + 1):
        steps = _num_steps(tree_depth, k, max_depth)
        sel = select(tree, steps, k, score_all_nodes=not on_host)
        parent = torch.where(sel.expand, sel.parent, 0)  # [R]
        slot = torch.where(sel.expand, sel.slot, dummy_slot)
        action = tree.actions[rows, parent, slot]
        ev = session.expand(parent, action, torch.full((r,), k, dtype=torch.long, device=device))
        prior_k = masked_softmax(ev.prior_logits.to(dtype), legal)
        add_node(tree, sel, k, prior_k, ev.reward.to(dtype), ev.value.to(dtype))
        backup(tree, sel, cfg.discount, cfg.c1, cfg.c2)
        if tree_depth is not None:
            tree_depth = max(tree_depth, int(sel.depth.max()))

    visits, q = root_children(tree)  # [R, A]
    total = visits.sum(dim=1, keepdim=True)
    return SearchOutput(
        action=choose_action(visits, prior, cfg.temperature, greedy, generator),
        policy=visits / total,
        visit_counts=visits.long(),
        root_value=(visits * q).sum(dim=1) / total.squeeze(1),
        q_values=q,
    )
