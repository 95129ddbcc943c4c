"""Observation encoder for VisualMatch's (3, 5, 5) egocentric views -> normalized latent z of size D.

The paper's VisualMatch encoder table: three 3x3 convs (stride 1, padding 1) of widths C/4, C/2, C
(16, 32, 64 at ``model.encoder_channels=64``), each followed by a normalization and LeakyReLU, then
a global average pool, Linear(C -> D) and the latent normalization (SimNorm).

The normalization is GroupNorm with one group (a per-view LayerNorm over channels and cells), not
the paper's BatchNorm, for the reasons the frame encoder gives (``model/encoder.py``): a view's latent
depends on that view alone, in training, in the EMA target and in the search. One group, rather
than one per channel, keeps the relative strength of the channels, which is what tells the colours apart.
"""
from __future__ import annotations

import torch
from torch import Tensor, nn

from unizero_mt.config import ModelConfig
from unizero_mt.model.latent_norm import LatentNormLayer
from unizero_mt.tasks.visual_match import OBS_SHAPE


class VisualMatchEncoder(nn.Module):
    obs_shape = OBS_SHAPE

    def __init__(self, cfg: ModelConfig, norm: LatentNormLayer | None = None):
        super().__init__()
        c = cfg.encoder_channels
        if c % 4:
            raise ValueError(f"model.encoder_channels must be a multiple of 4 (widths C/4, C/2, C), got {c}")
        layers: list[nn.Module] = []
        cin = OBS_SHAPE[0]
        for width in (c // 4, c // 2, c):
            layers += [nn.Conv2d(cin, width, kernel_size=3, padding=1, bias=False), nn.GroupNorm(1, width),
                       nn.LeakyReLU(inplace=True)]
            cin = width
        self.trunk = nn.Sequential(*layers, nn.AdaptiveAvgPool2d(1), nn.Flatten())
        self.proj = nn.Linear(c, cfg.latent_dim)
        self.norm = norm or LatentNormLayer(cfg.latent_norm, cfg.simnorm_dim, cfg.simnorm_temperature)

    def forward(self, views: Tensor, task_ids: Tensor | None = None, groups: object = None) -> Tensor:
        """uint8 [N, *S, 3, 5, 5] -> normalized latents [N, *S, D]; ``task_ids`` and ``groups`` are unused (the
        signature is every representation network's, ``model/representation.py``)."""
        if views.shape[-3:] != OBS_SHAPE or views.dim() < 4:
            raise ValueError(f"views must be [N, ..., {', '.join(map(str, OBS_SHAPE))}], got {tuple(views.shape)}")
        lead = views.shape[:-3]
        x = self.trunk(views.reshape(-1, *OBS_SHAPE).to(torch.float32) / 255.0)  # [N, C]
        return self.norm(self.proj(x)).view(*lead, -1)  # [N, *S, D]
