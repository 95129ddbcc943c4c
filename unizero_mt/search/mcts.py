"""One batched MuZero-style MCTS over every root of every task (UniZero section 3.3, appendix B.1.1).

Each simulation descends all trees at once (``tree.select``), makes exactly one
``session.expand`` call for the whole batch, and backs up all paths at once. No Python loop runs
over roots.

There is no depth cap: every simulation expands one new node, node id ``k`` at simulation ``k``,
however deep the tree has grown (the model's rotary, sliding-window attention keeps any depth
exact, see ``unizero_mt.model.unizero.search_inference``).

Where the tree lives: on the model's device, as torch tensors. Latents and KV never leave the model
and nothing crosses to the host per simulation on an accelerator: at simulation k the descent
covers k levels (a tree is at most k - 1 deep before it), PUCT scores every node once, and the
path is built by pointer doubling in about log2(k) gathers, so no step waits on the device. On a
CPU, where reading a number costs nothing and arithmetic dominates, the exact tree depth is read
once per simulation and only the path's nodes are scored (``interface.host_driven``). ``python -m
unizero_mt.bench search`` measures both ways, with flat and peaked priors (deep trees). A host
(numpy) tree would save little on a CPU, and on an accelerator it would pull every evaluation
(reward, value, A logits per root) to the host and push node ids back each simulation, a device
sync per simulation that also stops the model's kernels from queueing ahead.
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch
from torch import Tensor

from unizero_mt.config import SearchConfig
from unizero_mt.search import interface
from unizero_mt.search.interface import NodeEval, SearchSession, tree_size
from unizero_mt.search.tree import Selection, Tree, add_node, backup, init_tree, masked_softmax, root_children, select


@dataclass
class SearchOutput:
    action: Tensor  # [R] long, chosen action
    policy: Tensor  # [R, A] float, normalized root visit counts (the improved policy target pi)
    visit_counts: Tensor  # [R, A] long
    root_value: Tensor  # [R] float, visit-weighted mean of the values backed up into the root
    q_values: Tensor  # [R, A] float, root Q (unnormalized), 0 for unvisited actions
    leaf_depth: Tensor  # [R, K] long, depth of the node simulation k created (how far the search planned)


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


# On the host, trees at least this deep are descended the accelerator way: scoring every node once
# and pointer doubling beat scoring the path level by level there (``bench search``, peaked prior).
HOST_DEEP_TREE = 8
# ... and so are small batches of trees from the start (roots x nodes x slots up to this): scoring them all
# costs less than the ~20 small ops of each path level (``bench search`` at minatar_cpu's 16 roots x 17 nodes x
# 6 actions: 1.7 ms per simulation all scored, 2.2 to 2.5 ms level by level on a 2-core EPYC).
HOST_SMALL_TREE = 4096


def simulate(tree: Tree, cfg: SearchConfig, evaluate: Callable[[Selection, Tensor], tuple[Tensor, Tensor, Tensor]],
             on_host: bool) -> Tensor:
    """The simulations of a search: descend, evaluate the new leaf, store it, back up; leaf depths [R, sims].

    ``evaluate(sel, node)`` -> (prior [R, S], reward [R], value [R]) of new node ids ``node`` [R]
    below ``sel.parent`` at ``sel.slot``. ``on_host``: the CPU way (read the tree depth each
    simulation) or the accelerator way (no read).
    """
    r = tree.visits.shape[0]
    small = tree.edges.shape[0] * tree.edges.shape[1] * tree.edges.shape[3] <= HOST_SMALL_TREE
    tree_depth = 0
    leaf_depths = []
    for k in range(1, cfg.num_simulations + 1):
        sel = select(tree, tree_depth + 1 if on_host else k, k,
                     score_all_nodes=not on_host or small or tree_depth >= HOST_DEEP_TREE)
        prior, reward, value = evaluate(sel, torch.full((r,), k, dtype=torch.long, device=tree.visits.device))
        add_node(tree, sel, k, prior, reward, value)
        backup(tree, sel, cfg.discount, cfg.c1, cfg.c2)
        leaf_depths.append(sel.depth)
        if on_host:
            tree_depth = max(tree_depth, int(sel.depth.max()))
    return torch.stack(leaf_depths, dim=1)


def root_summary(tree: Tree) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Root child visits [R, S], Q [R, S], normalized visits (the policy target) [R, S] and value [R]."""
    visits, q = root_children(tree)
    total = visits.sum(dim=1, keepdim=True)
    return visits, q, visits / total, (visits * q).sum(dim=1) / total.squeeze(1)


def run_search(session: SearchSession, root: NodeEval, legal: Tensor, cfg: SearchConfig, *,
               add_noise: bool, greedy: bool, generator: torch.Generator | None = None,
               on_host: bool | None = None) -> SearchOutput:
    """Run ``cfg.num_simulations`` simulations from every root; results on root.prior_logits.device.

    The session's store must hold ``tree_size(cfg.num_simulations)`` nodes per root.

    root: the model's evaluation of the roots (its ``reward`` is ignored); legal [R, A] bool, at
    least one legal action per root, applied at every node. Statistics are kept in float64 when
    the model gives float64 values, else float32. Deterministic given ``generator``; with noise
    off and greedy action choice a root's result does not depend on the other roots in the batch.
    ``on_host``: run the CPU way or the accelerator way (default: ``interface.host_driven(device)``).
    """
    device = root.prior_logits.device
    dtype = torch.promote_types(root.value.dtype, torch.float32)
    legal = legal.to(device=device, dtype=torch.bool)
    num_nodes = tree_size(cfg.num_simulations)
    if session.num_nodes != num_nodes:
        raise ValueError(f"the session stores {session.num_nodes} nodes per root; {cfg.num_simulations} "
                         f"simulations need {num_nodes}")
    if not bool(legal.any(dim=1).all()):
        raise ValueError("every root needs at least one legal action")
    r = legal.shape[0]

    prior = masked_softmax(root.prior_logits.to(dtype), legal)  # [R, A]
    if add_noise:
        noise = dirichlet_noise(legal, cfg.dirichlet_alpha, generator).to(dtype)
        prior = (1.0 - cfg.noise_weight) * prior + cfg.noise_weight * noise
    tree = init_tree(prior, root.value.to(dtype), legal, num_nodes)
    rows = torch.arange(r, device=device)

    def evaluate(sel: Selection, node: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        ev = session.expand(sel.parent, tree.actions[rows, sel.parent, sel.slot], node)
        return masked_softmax(ev.prior_logits.to(dtype), legal), ev.reward.to(dtype), ev.value.to(dtype)

    leaf_depth = simulate(tree, cfg, evaluate, interface.host_driven(device) if on_host is None else on_host)
    visits, q, policy, root_value = root_summary(tree)  # [R, A]
    return SearchOutput(
        action=choose_action(visits, prior, cfg.temperature, greedy, generator),
        policy=policy,
        visit_counts=visits.long(),
        root_value=root_value,
        q_values=q,
        leaf_depth=leaf_depth,
    )
