"""Per-task prediction heads, all tasks evaluated in one batched matmul.

Each head set is a two-layer GELU MLP whose weights are stacked over tasks, ``[T, in, out]``.
``TaskGroups`` packs a batch's rows into ``[T, M, in]`` (M = most rows of any task, zero rows
as padding) so a head is one ``baddbmm`` per layer whatever the mix of tasks; gathering a weight
matrix per sample would cost ``B * in * out`` memory instead. Padding rows are zeros and are
never read back, so a task's weights get gradient from that task's rows only.
"""
from __future__ import annotations

import math

import torch
from torch import Tensor, nn

from unizero_mt.model.latent_norm import LatentNormLayer


class TaskGroups:
    """The packing of a batch by head set, computed once per batch of task ids.

    Sizing the pack needs the largest task count on the host. Without ``capacity`` it is read
    from the device (one sync); callers that know it from host-side task ids pass it (the
    learner, reanalyze), or build the groups once for ids that never change (an actor's env slots).
    The counts are a scatter, not ``torch.bincount``, which reads its input's range to the host on CUDA.
    """

    def __init__(self, head_ids: Tensor, num_sets: int, capacity: int | None = None):
        """``capacity``, when given, must be the exact largest count of one head set in ``head_ids``."""
        self.num_sets = num_sets
        self.size = head_ids.shape[0]
        if num_sets == 1:
            self.index: Tensor | None = None
            self.capacity = self.size
            return
        counts = torch.zeros(num_sets, dtype=torch.long, device=head_ids.device)  # [T]
        try:  # an id out of range fails here on a CPU (a device-side assert on CUDA)
            counts.scatter_add_(0, head_ids, torch.ones_like(head_ids))
        except RuntimeError as err:
            raise ValueError(f"task ids must be in [0, {num_sets}): {err}") from None
        self.capacity = int(counts.max()) if capacity is None else capacity
        order = torch.argsort(head_ids, stable=True)
        first = torch.cumsum(counts, 0) - counts  # [T] first sorted position of each task
        rank = torch.empty_like(head_ids)
        rank[order] = torch.arange(self.size, device=head_ids.device) - first[head_ids[order]]
        self.index = head_ids * self.capacity + rank  # [B] row of each sample in the pack

    def pack(self, x: Tensor) -> Tensor:
        """[B, *S, F] -> [T, M * prod(S), F]."""
        if self.index is None:
            return x.reshape(1, -1, x.shape[-1])
        packed = x.new_zeros(self.num_sets * self.capacity, *x.shape[1:]).index_copy(0, self.index, x)
        return packed.view(self.num_sets, -1, x.shape[-1])

    def unpack(self, y: Tensor, shape: torch.Size) -> Tensor:
        """[T, M * prod(S), F'] -> [*shape, F'] with shape = (B, *S)."""
        if self.index is None:
            return y.reshape(*shape, y.shape[-1])
        return y.reshape(self.num_sets * self.capacity, *shape[1:], y.shape[-1]).index_select(0, self.index)


class TaskLinear(nn.Module):
    """A Linear per head set: weight [T, in, out], applied to packed rows [T, N, in]."""

    def __init__(self, num_sets: int, fan_in: int, fan_out: int, zero_init: bool = False):
        super().__init__()
        self.weight = nn.Parameter(torch.empty(num_sets, fan_in, fan_out))
        self.bias = nn.Parameter(torch.zeros(num_sets, fan_out))
        if zero_init:
            nn.init.zeros_(self.weight)
        else:
            bound = 1 / math.sqrt(fan_in)
            nn.init.uniform_(self.weight, -bound, bound)

    def forward(self, x: Tensor) -> Tensor:
        return torch.baddbmm(self.bias.unsqueeze(1), x, self.weight)  # [T, N, out]


class TaskMLP(nn.Module):
    def __init__(self, num_sets: int, dim: int, hidden: int, out: int, zero_init: bool = False):
        super().__init__()
        self.fc1 = TaskLinear(num_sets, dim, hidden)
        self.act = nn.GELU()
        self.fc2 = TaskLinear(num_sets, hidden, out, zero_init)

    def forward(self, x: Tensor) -> Tensor:
        return self.fc2(self.act(self.fc1(x)))


class DecisionHead(nn.Module):
    """At state tokens: policy logits [.., A] and value logits [.., bins].

    The last layers of policy and value start at zero, so an untrained model proposes a uniform
    prior and a value of 0 (as LightZero initializes them).
    """

    def __init__(self, num_sets: int, dim: int, hidden: int, num_actions: int, bins: int):
        super().__init__()
        self.policy = TaskMLP(num_sets, dim, hidden, num_actions, zero_init=True)
        self.value = TaskMLP(num_sets, dim, hidden, bins, zero_init=True)

    def forward(self, h: Tensor, groups: TaskGroups) -> tuple[Tensor, Tensor]:
        x = groups.pack(h)
        shape = h.shape[:-1]
        return groups.unpack(self.policy(x), shape).float(), groups.unpack(self.value(x), shape).float()


class DynamicsHead(nn.Module):
    """At action tokens: the next latent [.., D] (latent-normalized) and reward logits [.., bins]."""

    def __init__(self, num_sets: int, dim: int, hidden: int, bins: int, norm: LatentNormLayer):
        super().__init__()
        self.latent = TaskMLP(num_sets, dim, hidden, dim)
        self.reward = TaskMLP(num_sets, dim, hidden, bins, zero_init=True)
        self.norm = norm

    def forward(self, h: Tensor, groups: TaskGroups) -> tuple[Tensor, Tensor]:
        x = groups.pack(h)
        shape = h.shape[:-1]
        next_latent = self.norm(groups.unpack(self.latent(x), shape).float())
        return next_latent, groups.unpack(self.reward(x), shape).float()
