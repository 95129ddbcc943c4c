"""MinAtar's own observations: [C, 10, 10] boolean planes -> normalized latent z of size D.

The network is the one MinAtar's baselines use (Young & Tian 2019): one 3x3 convolution of
``model.plane_channels`` (16) filters without padding (10x10 -> 8x8), ReLU, and one linear layer, here
straight into the latent (D units; 128 in the CPU presets, MinAtar's hidden width) and the latent
normalization (SimNorm). A 10x10 grid needs no downsampling: every cell is one object, and one 3x3
layer already sees an object's neighbours. One addition: a LayerNorm over the conv's [F, 8, 8]
features before the ReLU (``GroupNorm(1, F)``; the frame encoder normalizes its conv features too).
Planes are sparse 0/1 maps; without it the latent's logits came out ~10x smaller than the frame
encoder's (std 0.09 against 0.87 at init), the SimNorm groups stayed near uniform (next-latent loss
~0.01), and both seeds of ``minatar_cpu`` were at or below random at 5,000 env steps.

``model.plane_res_blocks`` (0 by default) adds that many residual blocks of the frame encoder's kind
(two 3x3 convs at 8x8 with padding, GroupNorm, LeakyReLU) between the first conv and the linear layer:
the default network is nearly linear in its input (one ReLU), where the frame encoder that learned the
MinAtar check has ten convs; a block costs 0.59 MFLOP and 4,672 parameters at 16 filters.

With 16 filters and D = 128 it has 132,112 parameters and does 0.37 MFLOP per observation at C = 6
(Breakout + SpaceInvaders; 132,688 and 0.45 MFLOP at C = 10, all five games); the 64x64 frame encoder
at 16 channels does 9.0 MFLOP. ``plane_encoder_cost`` gives both numbers for any size.

Games differ in their channel counts (4 to 10); a suite's planes are zero-padded to its widest game
and each task keeps a channel mask [T, C]. Channels outside a row's mask are replaced by 0 with
``torch.where`` before the convolution, so whatever is stored there (even NaN) cannot change a latent,
and the conv weights of a padded channel get no gradient from that task.
"""
from __future__ import annotations

from torch import Tensor, nn
from torch.nn import functional as F

import torch

from unizero_mt.model.encoder import ResBlock
from unizero_mt.model.latent_norm import LatentNormLayer

GRID = 10  # MinAtar's board is 10 x 10
KERNEL = 3


def plane_encoder_cost(channels: int, filters: int, latent_dim: int, res_blocks: int = 0) -> tuple[int, int]:
    """(parameters, FLOPs per observation; a multiply-add counts 2) of ``PlaneEncoder``."""
    side = GRID - KERNEL + 1
    conv_params = filters * channels * KERNEL * KERNEL + filters + 2 * filters  # with the norm's scale and shift
    block_params = 2 * (filters * filters * KERNEL * KERNEL + 2 * filters)  # two bias-free convs and their norms
    proj_params = filters * side * side * latent_dim + latent_dim
    block_flops = 2 * 2 * side * side * filters * filters * KERNEL * KERNEL
    flops = (2 * side * side * filters * channels * KERNEL * KERNEL + res_blocks * block_flops
             + 2 * filters * side * side * latent_dim)
    return conv_params + res_blocks * block_params + proj_params, flops


class PlaneEncoder(nn.Module):
    """uint8 planes [B, *S, C, 10, 10] of tasks ``task_ids`` [B] -> latents [B, *S, D]."""

    def __init__(self, channel_mask: Tensor, filters: int, latent_dim: int, norm: LatentNormLayer,
                 res_blocks: int = 0):
        """``channel_mask`` [T, C] bool: task k's planes are its first ``channel_mask[k].sum()`` channels."""
        super().__init__()
        self.register_buffer("channel_mask", channel_mask.clone(), persistent=False)  # [T, C]
        self.channels = channel_mask.shape[1]
        self.conv = nn.Conv2d(self.channels, filters, kernel_size=KERNEL)
        self.feature_norm = nn.GroupNorm(1, filters)  # LayerNorm over the [F, 8, 8] map
        self.blocks = nn.Sequential(*[ResBlock(filters) for _ in range(res_blocks)])
        side = GRID - KERNEL + 1
        self.proj = nn.Linear(filters * side * side, latent_dim)
        self.norm = norm

    def forward(self, planes: Tensor, task_ids: Tensor | None = None, groups: object = None) -> Tensor:
        """``groups`` is unused (one shared network); the signature is every representation network's."""
        if task_ids is None:
            raise ValueError("planes are masked per task: pass task_ids")
        if planes.shape[-3:] != (self.channels, GRID, GRID):
            raise ValueError(f"planes must be [B, ..., {self.channels}, {GRID}, {GRID}], got {tuple(planes.shape)}")
        lead = planes.shape[:-3]
        mask = self.channel_mask[task_ids].view(task_ids.shape[0], *([1] * (len(lead) - 1)), self.channels, 1, 1)
        x = torch.where(mask, planes.to(torch.float32), torch.zeros((), device=planes.device))
        h = self.blocks(F.relu(self.feature_norm(self.conv(x.reshape(-1, self.channels, GRID, GRID)))))  # [N, F, 8, 8]
        return self.norm(self.proj(h.flatten(1))).view(*lead, -1)  # [B, *S, D]
