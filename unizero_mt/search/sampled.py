"""Sampled MCTS for continuous actions (UniZero appendix "Extension to Continuous Action Spaces", Sampled MuZero).

Every expanded node samples K = ``search.num_sampled_actions`` (20) actions from the policy's
proposal beta = pi (the tanh-Gaussian of ``unizero_mt.model.gaussian_policy``); its K child slots
are those actions. The batched tree of ``unizero_mt.search.tree`` is used unchanged: its
``actions`` table maps (node, slot) to a row of ``SampledTable.actions``, the per-node tensor of
sampled action vectors kept on the search's device, and the session is handed that vector.

Prior. Sampled MuZero replaces the PUCT prior of a sampled action by (beta_hat / beta) * pi, with
beta_hat the empirical distribution of the K samples. With beta = pi, as here, that is beta_hat:
1/K per distinct sample, the paper's "uniform policy" in PUCT (LightZero's ctree scores 1/K the
same way). Samples are not always distinct: tanh rounds to exactly +-1 far from 0 in float32
(the std is bounded below, so a narrow policy alone does not collapse them). Equal samples are one
action: ``merge_duplicates`` gives the first of them the empirical prior (2/K for an action drawn
twice) and makes the others unselectable (PUCT prior -inf, so score -inf: the exploration
coefficient is positive), so they get no visits and no policy target. At the root, while
collecting, the paper's Dirichlet(``dirichlet_alpha``) noise over the distinct samples is mixed in
with weight ``noise_weight``. (LightZero mixes the noise into the stored priors but its score reads 1/K, so
there the noise does not reach the selection; here it does.)

Policy target. The root's normalized visit counts over its K samples, N(a_i) / sum_b N(a_b), and
the samples themselves: the learner's loss is -sum_i pi_hat(a_i) log pi_theta(a_i)
(``Gaussian.cross_entropy``), the sample-based policy-improvement step of Sampled MuZero, where
the samples' density beta = pi is what the uniform prior corrects for.

Selection, backup, the min-max Q normalization and the CPU/accelerator ways are those of
``unizero_mt.search.mcts``; nothing loops over roots.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import torch
from torch import Tensor

from unizero_mt.config import SearchConfig
from unizero_mt.model.gaussian_policy import Gaussian
from unizero_mt.search import interface
from unizero_mt.search.interface import tree_size
from unizero_mt.search.mcts import choose_action, dirichlet_noise, root_summary, simulate
from unizero_mt.search.tree import Selection, Tree, init_tree


@dataclass
class SampledNodeEval:
    """The model's evaluation of a batch of fresh nodes (one per root), continuous actions."""

    reward: Tensor  # [R] float, predicted reward on the edge into the node (0 for roots)
    policy: Gaussian  # [R, A] proposal over the padded action vector
    value: Tensor  # [R] float


class SampledSearchSession(Protocol):
    """A model-side tree store for one batched sampled search (``SearchSession`` with action vectors)."""

    num_nodes: int  # tree_size(num_simulations) of the search it serves

    def expand(self, parent: Tensor, action: Tensor, node: Tensor) -> SampledNodeEval:
        """Evaluate child ``node`` [R] (long) of ``parent`` [R] (long) reached by ``action`` [R, A] (float)."""
        ...


@dataclass
class SampledTable:
    """The K action vectors sampled at every node of every tree, on the search's device."""

    actions: Tensor  # [R, N+1, K, A] float; rows of unexpanded nodes (and NULL) are 0

    @staticmethod
    def empty(roots: int, num_nodes: int, num_samples: int, action_size: int, dtype: torch.dtype,
              device: torch.device) -> SampledTable:
        return SampledTable(torch.zeros(roots, num_nodes + 1, num_samples, action_size, dtype=dtype, device=device))

    def slot_rows(self) -> Tensor:
        """The tree's slot -> action table [R, N+1, K]: slot s of node n is row n * K + s of ``flat``."""
        r, n1, k, _ = self.actions.shape
        return (torch.arange(n1, device=self.actions.device)[:, None] * k
                + torch.arange(k, device=self.actions.device)).expand(r, n1, k)

    def lookup(self, rows: Tensor) -> Tensor:
        """Action vectors [R, A] of table rows [R] (one per tree)."""
        r, n1, k, a = self.actions.shape
        return self.actions.view(r, n1 * k, a)[torch.arange(r, device=rows.device), rows]


@dataclass
class SampledSearchOutput:
    action: Tensor  # [R, A] float, the chosen root sample (0 on padded dims)
    slot: Tensor  # [R] long, its index among the root's K samples
    root_actions: Tensor  # [R, K, A] float, the root's sampled actions (the policy target's support)
    policy: Tensor  # [R, K] float, normalized root visit counts over root_actions (the policy target)
    visit_counts: Tensor  # [R, K] long
    prior: Tensor  # [R, K] float, the root prior searched with (1/K per distinct sample, 0 on merged ones; noised
    # when collecting)
    root_value: Tensor  # [R] float, visit-weighted mean of the root's child Q
    q_values: Tensor  # [R, K] float, root Q (unnormalized), 0 for unvisited samples
    leaf_depth: Tensor  # [R, sims] long, depth of the node each simulation created


def merge_duplicates(actions: Tensor, dtype: torch.dtype) -> tuple[Tensor, Tensor]:
    """Sampled MuZero's (beta_hat / beta) * pi = beta_hat over K samples [R, K, A] of beta = pi, equal samples
    merged: (prior [R, K], merged [R, K] bool). The first of each group of equal samples has its count / K,
    the later ones (``merged``) 0; all distinct: 1/K each."""
    k = actions.shape[-2]
    same = (actions.unsqueeze(-2) == actions.unsqueeze(-3)).all(-1)  # [R, K, K]
    earlier = torch.ones(k, k, dtype=torch.bool, device=actions.device).tril(-1)  # [i, j]: j < i
    merged = (same & earlier).any(-1)
    prior = torch.where(merged, 0.0, same.sum(-1).to(dtype) / k)
    return prior, merged


def _unselectable(prior: Tensor, merged: Tensor) -> Tensor:
    """The prior the tree stores: -inf on merged slots, which PUCT then never picks."""
    return prior.masked_fill(merged, -torch.inf)


def run_sampled_search(session: SampledSearchSession, root: SampledNodeEval, cfg: SearchConfig, *, add_noise: bool,
                       greedy: bool, generator: torch.Generator | None = None,
                       on_host: bool | None = None) -> SampledSearchOutput:
    """``cfg.num_simulations`` simulations from every root, K = ``cfg.num_sampled_actions`` samples per node.

    root: the model's evaluation of the roots (its ``reward`` is ignored). Deterministic given
    ``generator``, which draws the samples (root first, then one [R, K, A] draw per simulation),
    the root noise and the action choice. ``on_host``: as in ``run_search``.
    """
    device = root.value.device
    dtype = torch.promote_types(root.value.dtype, torch.float32)
    num_nodes = tree_size(cfg.num_simulations)
    if session.num_nodes != num_nodes:
        raise ValueError(f"the session stores {session.num_nodes} nodes per root; {cfg.num_simulations} "
                         f"simulations need {num_nodes}")
    r, a = root.policy.mean.shape
    k = cfg.num_sampled_actions
    table = SampledTable.empty(r, num_nodes, k, a, root.policy.mean.dtype, device)
    table.actions[:, 0] = root.policy.sample(k, generator)

    prior, merged = merge_duplicates(table.actions[:, 0], dtype)
    if add_noise:
        noise = dirichlet_noise(~merged, cfg.dirichlet_alpha, generator)
        prior = (1.0 - cfg.noise_weight) * prior + cfg.noise_weight * noise.to(dtype)
    tree: Tree = init_tree(_unselectable(prior, merged), root.value.to(dtype),
                           torch.ones(r, k, dtype=torch.bool, device=device), num_nodes)
    tree.actions = table.slot_rows()
    rows = torch.arange(r, device=device)

    def evaluate(sel: Selection, node: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        action = table.lookup(tree.actions[rows, sel.parent, sel.slot])  # [R, A]
        ev = session.expand(sel.parent, action, node)
        samples = ev.policy.sample(k, generator)
        table.actions[rows, node] = samples
        return _unselectable(*merge_duplicates(samples, dtype)), ev.reward.to(dtype), ev.value.to(dtype)

    leaf_depth = simulate(tree, cfg, evaluate, interface.host_driven(device) if on_host is None else on_host)
    visits, q, policy, root_value = root_summary(tree)  # [R, K]
    slot = choose_action(visits, prior, cfg.temperature, greedy, generator)
    root_actions = table.actions[:, 0]
    return SampledSearchOutput(
        action=root_actions[rows, slot],
        slot=slot,
        root_actions=root_actions,
        policy=policy,
        visit_counts=visits.long(),
        prior=prior,
        root_value=root_value,
        q_values=q,
        leaf_depth=leaf_depth,
    )
