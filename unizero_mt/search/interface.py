"""The contract between the search and a world model.

The search never sees latents or KV caches: the model keeps them on its own device, indexed
by (root, node id), and the search only passes node ids and actions. Node 0 of every tree is
the root; node ``k`` (1 <= k <= num_simulations) is created by the k-th simulation, so a search
of ``num_simulations`` needs ``tree_size(num_simulations)`` nodes: the model's store is built with
that size and ``run_search`` reads it back from the session.

The search imports nothing from the models: a discrete node evaluation carries prior logits
(``NodeEval``), a continuous one a ``Proposal`` the sampled search draws actions from
(``SampledNodeEval``); any world model whose sessions return these can be searched.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import torch


def tree_size(num_simulations: int) -> int:
    """Nodes of one search tree: the root plus one per simulation."""
    return num_simulations + 1


def host_driven(device: torch.device) -> bool:
    """How a search runs on ``device``; both ways give the same search.

    On a CPU (True) reading a number costs nothing and arithmetic dominates: the search reads the
    tree depth each simulation and, while the tree is shallow, PUCT scores only the nodes on the
    path; the model's session reads its parents' depth to gather only the path K/V that exists.
    Elsewhere (False) nothing waits on the device: PUCT scores every node once per simulation,
    which needs about half the kernel launches (``python -m unizero_mt.bench search`` counts them).
    """
    return device.type == "cpu"


@dataclass
class NodeEval:
    """What the model says about a batch of freshly evaluated nodes (one per root)."""

    reward: torch.Tensor  # [R] float, predicted reward on the edge into the node (0 for roots)
    prior_logits: torch.Tensor  # [R, A] float, policy logits at the node
    value: torch.Tensor  # [R] float, scalar value estimate at the node

    def __post_init__(self) -> None:
        r = self.prior_logits.shape[0]
        assert self.reward.shape == (r,) and self.value.shape == (r,), (
            f"NodeEval shapes: reward {tuple(self.reward.shape)}, value {tuple(self.value.shape)}, "
            f"prior_logits {tuple(self.prior_logits.shape)}")


class Proposal(Protocol):
    """A batch of distributions over padded action vectors [R, A] that the sampled search draws from."""

    mean: torch.Tensor  # [R, A], its shape gives R and A

    def sample(self, num_samples: int, generator: torch.Generator | None = None) -> torch.Tensor:
        """[R, K, A] actions."""
        ...


@dataclass
class SampledNodeEval:
    """The model's evaluation of a batch of fresh nodes (one per root), continuous actions."""

    reward: torch.Tensor  # [R] float, predicted reward on the edge into the node (0 for roots)
    policy: Proposal  # [R, A] proposal over the padded action vector
    value: torch.Tensor  # [R] float


class SearchSession(Protocol):
    """A model-side tree store for one batched search."""

    num_nodes: int  # nodes the store holds per root: tree_size(num_simulations) of the search it serves

    def expand(self, parent: torch.Tensor, action: torch.Tensor, node: torch.Tensor) -> NodeEval | SampledNodeEval:
        """Evaluate child ``node`` [R] reached from ``parent`` [R] by ``action`` ([R] long, or [R, A] float for a
        continuous model; all on device): a ``NodeEval``, or a ``SampledNodeEval`` for a continuous model.

        Stores the child's state (latent, KV) under ``node`` so later expansions can descend from it.
        """
        ...
