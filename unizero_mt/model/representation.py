"""The representation network h of a suite: one builder for every kind of observation.

A suite is one kind (``config.validate``), and each kind has its own encoder into the
same normalized latent (SimNorm by default), so the transformer, heads, search and learner never
see the observation itself:

* ``frames``: uint8 RGB [3, 64, 64] (Atari; MinAtar with ``env.minatar_obs=frames``), the residual
  conv net of ``model/encoder.py``;
* ``planes``: uint8 [C, 10, 10] (MinAtar's own state), C padded over the suite with a per-task
  channel mask, ``model/plane_encoder.py``;
* ``views``: uint8 RGB [3, 5, 5] (VisualMatch's egocentric views), the three-conv encoder of the paper's
  VisualMatch table, ``model/visual_match_encoder.py``;
* ``vectors``: float [O] (DMControl), zero-padded with a per-task mask, the per-task MLP of
  ``model/padded_inputs.py``.

Every network built here is called the same way: ``net(obs [B, *S, *shape], task_ids [B], groups)``
-> latents [B, *S, D]; ``groups`` is the per-task packing only the vector MLP reads.
"""
from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

import numpy as np
import torch
from torch import Tensor, nn

from unizero_mt.config import ModelConfig
from unizero_mt.model.encoder import Encoder
from unizero_mt.model.latent_norm import LatentNormLayer
from unizero_mt.model.padded_inputs import TaskDims, VectorEncoder
from unizero_mt.model.plane_encoder import GRID, PlaneEncoder
from unizero_mt.model.visual_match_encoder import VisualMatchEncoder
from unizero_mt.tasks.base import FRAME_SHAPE
from unizero_mt.tasks.visual_match import OBS_SHAPE as VIEW_SHAPE


class ObsKind(str, Enum):
    frames = "frames"
    planes = "planes"
    views = "views"
    vectors = "vectors"


@dataclass(frozen=True)
class ObsSpec:
    """What one observation of a suite is, as the replay stores it and the encoder reads it."""

    kind: ObsKind
    mask: Tensor | None  # planes: [T, C] channel mask; vectors: [T, O] entry mask; frames, views: None

    @property
    def shape(self) -> tuple[int, ...]:
        if self.kind is ObsKind.frames:
            return FRAME_SHAPE
        if self.kind is ObsKind.views:
            return VIEW_SHAPE
        assert self.mask is not None
        width = int(self.mask.shape[1])
        return (width, GRID, GRID) if self.kind is ObsKind.planes else (width,)

    @property
    def dtype(self) -> type:
        """numpy dtype of the stored observation: one byte per pixel or board cell, float32 vectors."""
        return np.float32 if self.kind is ObsKind.vectors else np.uint8

    @property
    def per_task(self) -> bool:
        """Whether encoding needs the rows' task ids (the masks are per task)."""
        return self.kind not in (ObsKind.frames, ObsKind.views)

    @staticmethod
    def frames() -> ObsSpec:
        return ObsSpec(ObsKind.frames, None)

    @staticmethod
    def views() -> ObsSpec:
        return ObsSpec(ObsKind.views, None)

    @staticmethod
    def planes(channels: list[int]) -> ObsSpec:
        """Planes of games with ``channels[k]`` channels each, padded to the widest."""
        from unizero_mt.model.padded_inputs import prefix_masks

        return ObsSpec(ObsKind.planes, prefix_masks(channels))

    @staticmethod
    def vectors(dims: TaskDims) -> ObsSpec:
        return ObsSpec(ObsKind.vectors, dims.obs_mask)

    def zeros(self, *lead: int) -> torch.Tensor:
        """An all-zero batch [*lead, *shape] of this kind (benchmarks, FLOP counts)."""
        return torch.zeros(*lead, *self.shape, dtype=torch.float32 if self.kind is ObsKind.vectors else torch.uint8)


def build_representation(cfg: ModelConfig, spec: ObsSpec) -> nn.Module:
    """The encoder for ``spec``'s observations, ending in the latent normalization of ``cfg``."""
    norm = LatentNormLayer(cfg.latent_norm, cfg.simnorm_dim, cfg.simnorm_temperature)
    if spec.kind is ObsKind.frames:
        return Encoder(cfg, norm)
    if spec.kind is ObsKind.views:
        return VisualMatchEncoder(cfg, norm)
    assert spec.mask is not None
    if spec.kind is ObsKind.planes:
        return PlaneEncoder(spec.mask, cfg.plane_channels, cfg.latent_dim, norm, cfg.plane_res_blocks)
    num_tasks, width = spec.mask.shape
    dims = TaskDims(spec.mask, torch.ones(num_tasks, 1, dtype=torch.bool))  # the action mask is unused here
    return VectorEncoder(dims, cfg.head_hidden, cfg.latent_dim, norm)
