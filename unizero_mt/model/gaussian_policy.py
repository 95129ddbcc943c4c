"""The continuous-action decision head: a tanh-squashed diagonal Gaussian policy and the value.

As the paper's implementation (LightZero's sampled UniZero, with DI-engine's ``ReparameterizationHead``,
``sigma_type='conditioned'``, ``bound_type=None``): per action dim the head gives an unbounded mean
mu and a log-std clamped to [``model.policy_log_std_min``, ``LOG_STD_MAX``]; an action is
tanh(mu + std * eps), in (-1, 1). The floor is -5 (std 0.0067, under 1% of the action range), not
LightZero's -20 (std 2e-9): at -20 the K = 20 float32 samples of a node are all one action for any
|mu| >= 1, which the search would count K times. At -5 a node has two equal samples in 0.1% of
nodes at |mu| = 1 and 4.6% at |mu| = 3 (10,000 nodes each); farther out tanh itself rounds to +-1
whatever the std, and the search merges equal samples (``search.sampled``).

Log-probabilities are of the squashed distribution (the Gaussian's, minus the tanh Jacobian), taken
at actions clamped to +-``ACTION_CLAMP`` as LightZero does before inverting tanh. The policy's
last layer starts at zero, so an untrained head proposes N(0, 1) before the squash.

Padded action dims (a task with fewer dims than the suite's largest) have mean 0 and std 1, are
never sampled (the action is exactly 0 there) and add nothing to log-probabilities or entropies.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor, nn
from torch.nn import functional as F

from unizero_mt.model.heads import TaskGroups, TaskMLP

LOG_STD_MAX = 2.0
ACTION_CLAMP = 0.999
_LOG_SQRT_2PI = 0.5 * math.log(2 * math.pi)


@dataclass
class Gaussian:
    """A batch of tanh-squashed diagonal Gaussians over the padded action vector."""

    mean: Tensor  # [..., A] float, before the squash; 0 on padded dims
    std: Tensor  # [..., A] float, 1 on padded dims
    mask: Tensor  # [..., A] bool, the task's action dims

    def sample(self, num_samples: int, generator: torch.Generator | None = None) -> Tensor:
        """[..., K, A] actions in (-1, 1), exactly 0 on padded dims.

        The normals are drawn on the generator's device (CPU by default), so a seed gives the same
        actions on any device.
        """
        shape = (*self.mean.shape[:-1], num_samples, self.mean.shape[-1])
        src = generator.device if generator is not None else torch.device("cpu")
        eps = torch.randn(shape, generator=generator, device=src, dtype=self.mean.dtype).to(self.mean.device)
        x = self.mean.unsqueeze(-2) + self.std.unsqueeze(-2) * eps
        return torch.where(self.mask.unsqueeze(-2), torch.tanh(x), torch.zeros((), dtype=x.dtype, device=x.device))

    def log_prob(self, actions: Tensor) -> Tensor:
        """Log-density of actions [..., K, A] (on the task's dims) under each Gaussian [..., A] -> [..., K]."""
        a = actions.clamp(-ACTION_CLAMP, ACTION_CLAMP)
        x = torch.atanh(a)
        mean, std = self.mean.unsqueeze(-2), self.std.unsqueeze(-2)
        normal = -0.5 * ((x - mean) / std) ** 2 - torch.log(std) - _LOG_SQRT_2PI
        log_det = 2.0 * (math.log(2.0) - x - F.softplus(-2.0 * x))  # log |d tanh(x) / dx|, stable
        return torch.where(self.mask.unsqueeze(-2), normal - log_det, 0.0).sum(-1)

    def entropy(self) -> Tensor:
        """Entropy of the Gaussian before the squash, summed over the task's dims [...] (LightZero's bonus)."""
        return torch.where(self.mask, 0.5 + _LOG_SQRT_2PI + torch.log(self.std), 0.0).sum(-1)

    def cross_entropy(self, actions: Tensor, target: Tensor) -> Tensor:
        """-sum_k target_k log pi(a_k) [...] for sampled actions [..., K, A] and target weights [..., K].

        The paper's continuous policy loss, with the target the search's visit distribution over
        the K actions sampled at the root.
        """
        return -(target * self.log_prob(actions)).sum(-1)


class GaussianDecisionHead(nn.Module):
    """At state tokens: a Gaussian policy over the padded action vector and value logits [.., bins]."""

    def __init__(self, num_sets: int, dim: int, hidden: int, action_mask: Tensor, bins: int, log_std_min: float = -5.0):
        """``action_mask`` [T, A]: each task's action dims (``TaskDims.action_mask``); ``log_std_min``: the
        log-std floor (``model.policy_log_std_min``)."""
        super().__init__()
        if not log_std_min < LOG_STD_MAX:
            raise ValueError(f"log_std_min {log_std_min} must be below LOG_STD_MAX={LOG_STD_MAX}")
        self.log_std_min = log_std_min
        self.action_size = action_mask.shape[1]
        self.register_buffer("action_mask", action_mask.clone(), persistent=False)  # [T, A]
        self.policy = TaskMLP(num_sets, dim, hidden, 2 * self.action_size, zero_init=True)
        self.value = TaskMLP(num_sets, dim, hidden, bins, zero_init=True)

    def forward(self, h: Tensor, task_ids: Tensor, groups: TaskGroups) -> tuple[Gaussian, Tensor]:
        """h [B, *S, D], task_ids [B] (for the masks), ``groups`` packing the rows by head set."""
        x = groups.pack(h)
        shape = h.shape[:-1]
        out = groups.unpack(self.policy(x), shape).float()  # [B, *S, 2A]
        mask = self.action_mask[task_ids].view(shape[0], *([1] * (len(shape) - 1)), self.action_size)
        mask = mask.expand(*shape, self.action_size)
        mean, log_std = out.split(self.action_size, dim=-1)
        mean = torch.where(mask, mean, torch.zeros_like(mean))
        std = torch.where(mask, log_std.clamp(self.log_std_min, LOG_STD_MAX).exp(), torch.ones_like(log_std))
        return Gaussian(mean, std, mask), groups.unpack(self.value(x), shape).float()
