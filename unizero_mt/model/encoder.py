"""Observation encoder h: (3, 64, 64) uint8 frame -> normalized latent z of size D.

LightZero's residual downsampling conv net (the paper's appendix B.2), LeakyReLU activations:
conv stride 2 (C/2, 32x32) -> res blocks -> downsampling res block (C, 16x16) -> res blocks
-> avg pool (8x8) -> res blocks, then Linear(C*8*8 -> D) and the latent normalization.

Normalization is GroupNorm, not LightZero's BatchNorm: a frame's latent is then a function of
that frame alone in train and eval mode alike, so the learner's online pass, the EMA target
(whose BatchNorm running statistics would lag its weights) and the search (whose roots come in
arbitrary mixes of tasks) all see the same encoder, and no batch composition leaks across tasks.
It also lets a CPU encode a large batch in chunks, with the same result: an update's 600-900
frames have activations of ~100 MB per layer, which stream through memory at every op, while a
chunk's stay in cache. The activations run in place (a GroupNorm's backward needs its input, not
its output): 1.05-1.09x faster forward+backward over an update's 640 frames, 1.03-1.04x without
gradients over 896, on one core (``docs/bench/inplace/encoder_inplace_ab.py``).
"""
from __future__ import annotations

import math

import torch
from torch import Tensor, nn

from unizero_mt.config import ModelConfig
from unizero_mt.model.latent_norm import LatentNormLayer
from unizero_mt.tasks.base import FRAME_SHAPE

# Frames per encoder call on a CPU, measured on one core against the whole batch: without
# gradients 32 (1.9-2.0x faster on 896 frames), with them 64 (1.1-1.25x on 640 frames).
CPU_CHUNK_NO_GRAD = 32
CPU_CHUNK_GRAD = 64


def _norm(channels: int) -> nn.GroupNorm:
    return nn.GroupNorm(math.gcd(32, channels), channels)


def _conv3x3(cin: int, cout: int, stride: int = 1) -> nn.Conv2d:
    return nn.Conv2d(cin, cout, kernel_size=3, stride=stride, padding=1, bias=False)


class ResBlock(nn.Module):
    """Basic residual block; with stride 2 it halves the resolution and changes the width."""

    def __init__(self, cin: int, cout: int | None = None, stride: int = 1):
        super().__init__()
        cout = cout or cin
        self.conv1 = _conv3x3(cin, cout, stride)
        self.norm1 = _norm(cout)
        self.conv2 = _conv3x3(cout, cout)
        self.norm2 = _norm(cout)
        self.act = nn.LeakyReLU(inplace=True)
        self.shortcut = nn.Identity() if stride == 1 and cin == cout else _conv3x3(cin, cout, stride)

    def forward(self, x: Tensor) -> Tensor:
        y = self.act(self.norm1(self.conv1(x)))
        y = self.norm2(self.conv2(y))
        return self.act(y + self.shortcut(x))


class Encoder(nn.Module):
    def __init__(self, cfg: ModelConfig, norm: LatentNormLayer | None = None):
        super().__init__()
        c = cfg.encoder_channels
        if c % 2:
            raise ValueError(f"model.encoder_channels must be even, got {c}")
        self.stem = nn.Sequential(_conv3x3(FRAME_SHAPE[0], c // 2, stride=2), _norm(c // 2),
                                  nn.LeakyReLU(inplace=True))
        self.trunk = nn.Sequential(
            ResBlock(c // 2),  # 32x32
            ResBlock(c // 2, c, stride=2),  # 16x16
            ResBlock(c),
            nn.AvgPool2d(kernel_size=3, stride=2, padding=1),  # 8x8
            ResBlock(c),
            *[ResBlock(c) for _ in range(cfg.encoder_res_blocks)],
        )
        self.proj = nn.Linear(c * 8 * 8, cfg.latent_dim)
        self.norm = norm or LatentNormLayer(cfg.latent_norm, cfg.simnorm_dim, cfg.simnorm_temperature)

    def forward(self, frames: Tensor, task_ids: Tensor | None = None, groups: object = None) -> Tensor:
        """uint8 [N, *S, 3, 64, 64] -> normalized latents [N, *S, D]; one network for all tasks (``task_ids`` and
        ``groups`` are unused: the signature is every representation network's, ``model/representation.py``)."""
        if frames.shape[-3:] != FRAME_SHAPE or frames.dim() < 4:
            raise ValueError(f"frames must be [N, ..., {', '.join(map(str, FRAME_SHAPE))}], got {tuple(frames.shape)}")
        lead = frames.shape[:-3]
        frames = frames.reshape(-1, *FRAME_SHAPE)
        chunk = CPU_CHUNK_GRAD if torch.is_grad_enabled() else CPU_CHUNK_NO_GRAD
        parts = frames.split(chunk) if frames.device.type == "cpu" else [frames]
        features = [self.trunk(self.stem(part.to(torch.float32) / 255.0)).flatten(1) for part in parts]
        x = features[0] if len(features) == 1 else torch.cat(features)  # [N, C * 8 * 8]
        return self.norm(self.proj(x)).view(*lead, -1)  # [N, *S, D]
