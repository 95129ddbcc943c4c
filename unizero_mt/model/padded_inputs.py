"""Inputs of tasks whose observation and action sizes differ (DMControl): padding, masks, per-task adapters.

A suite's vectors are zero-padded to its largest size: observations to ``O`` floats, continuous
actions to ``A``; ``TaskDims`` keeps each task's valid prefix as boolean masks ``[T, O]`` and
``[T, A]``. The adapters are per task, stacked over tasks and applied to ``TaskGroups`` packs
(one batched matmul per layer, no loop over tasks), so a task's weights see that task's rows only:

* ``VectorEncoder``: observation [.., O] -> per-task MLP (Linear, LayerNorm, GELU, Linear) -> the
  latent normalization (SimNorm), i.e. the same shared latent space the conv encoder maps frames to.
* ``ActionEmbedding``: continuous action [.., A] -> per-task Linear -> token [.., D] (the paper:
  "for continuous action spaces, these can alternatively be embedded using a learnable linear layer").

Entries outside a row's mask are replaced by 0 before any arithmetic (``torch.where``, so even a
NaN there cannot leak), which also keeps the padded columns' weights at zero gradient.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch
from torch import Tensor, nn
from torch.nn import functional as F

from unizero_mt.model.heads import TaskGroups, TaskLinear
from unizero_mt.model.latent_norm import LatentNormLayer


def prefix_masks(sizes: Sequence[int]) -> Tensor:
    """[T, max(sizes)] bool: row k is True on its first sizes[k] entries."""
    if not sizes or min(sizes) < 1:
        raise ValueError(f"every task needs at least one dim, got sizes {list(sizes)}")
    return torch.arange(max(sizes))[None, :] < torch.tensor(sizes)[:, None]


@dataclass
class TaskDims:
    """Observation and action sizes of a suite's tasks, as masks over the padded vectors."""

    obs_mask: Tensor  # [T, O] bool
    action_mask: Tensor  # [T, A] bool

    @staticmethod
    def of(obs_dims: Sequence[int], action_dims: Sequence[int]) -> TaskDims:
        if len(obs_dims) != len(action_dims):
            raise ValueError(f"{len(obs_dims)} observation sizes for {len(action_dims)} action sizes")
        return TaskDims(prefix_masks(obs_dims), prefix_masks(action_dims))

    @property
    def num_tasks(self) -> int:
        return self.obs_mask.shape[0]

    @property
    def obs_size(self) -> int:
        return self.obs_mask.shape[1]

    @property
    def action_size(self) -> int:
        return self.action_mask.shape[1]

    def to(self, device: torch.device | str) -> TaskDims:
        return TaskDims(self.obs_mask.to(device), self.action_mask.to(device))


def pad_rows(x: Tensor, width: int) -> Tensor:
    """[N, w] -> [N, width] with zeros on the right (a task's env output to the suite's padded size)."""
    if x.shape[-1] > width:
        raise ValueError(f"rows of {x.shape[-1]} entries do not fit the padded width {width}")
    return F.pad(x, (0, width - x.shape[-1]))


def apply_mask(x: Tensor, mask: Tensor) -> Tensor:
    """x [B, *S, F] with each row's mask [B, F]: 0 outside the mask, whatever was there."""
    mask = mask.view(mask.shape[0], *([1] * (x.dim() - 2)), mask.shape[1])
    return torch.where(mask, x, torch.zeros((), dtype=x.dtype, device=x.device))


class VectorEncoder(nn.Module):
    """Per-task MLP from a padded observation [.., O] to a normalized latent [.., D]."""

    def __init__(self, dims: TaskDims, hidden: int, latent_dim: int, norm: LatentNormLayer):
        super().__init__()
        self.register_buffer("obs_mask", dims.obs_mask.clone(), persistent=False)  # [T, O]
        self.fc1 = TaskLinear(dims.num_tasks, dims.obs_size, hidden)
        self.fc2 = TaskLinear(dims.num_tasks, hidden, latent_dim)
        self.norm = norm

    def forward(self, obs: Tensor, task_ids: Tensor, groups: TaskGroups) -> Tensor:
        """obs [B, *S, O] float, task_ids [B], ``groups`` packing the B rows by task -> latents [B, *S, D]."""
        x = apply_mask(obs.float(), self.obs_mask[task_ids])
        h = self.fc1(groups.pack(x))  # [T, M * prod(S), hidden]
        h = F.gelu(F.layer_norm(h, h.shape[-1:]))
        return self.norm(groups.unpack(self.fc2(h), x.shape[:-1]))


class ActionEmbedding(nn.Module):
    """Per-task Linear from a padded continuous action [.., A] to an action token [.., D]."""

    def __init__(self, dims: TaskDims, dim: int):
        super().__init__()
        self.register_buffer("action_mask", dims.action_mask.clone(), persistent=False)  # [T, A]
        self.proj = TaskLinear(dims.num_tasks, dims.action_size, dim)

    def forward(self, actions: Tensor, task_ids: Tensor, groups: TaskGroups) -> Tensor:
        """actions [B, *S, A] float in [-1, 1] (0 on padded dims), task_ids [B] -> tokens [B, *S, D]."""
        x = apply_mask(actions, self.action_mask[task_ids])
        return groups.unpack(self.proj(groups.pack(x)), x.shape[:-1])
