"""Data augmentation of training frames (``train.augmentation``): EfficientZero's random shift, Atari frames only.

``shift``: each window's frames are padded by 4 pixels (edge replicated) and cropped back to 64 x 64
at one random offset per window, the same for all of its steps (EfficientZero shifts a sample's
stacked frames together). Frames stay uint8. LightZero's MuZero adds a random intensity scale; that
is not done here. Offsets come from torch's global CPU generator, which checkpoints save.
"""
from __future__ import annotations

import torch
from torch import Tensor
from torch.nn import functional as F

from unizero_mt.config import Augmentation
from unizero_mt.tasks.base import FRAME_SHAPE

SHIFT_PAD = 4


def random_shift(frames: Tensor, pad: int = SHIFT_PAD) -> Tensor:
    """uint8 frames [B, S, C, H, W] -> the same, each window b shifted by one offset in [-pad, pad]^2."""
    b, s, c, h, w = frames.shape
    padded = F.pad(frames.reshape(b, s * c, h, w).float(), (pad, pad, pad, pad), mode="replicate")
    offsets = torch.randint(0, 2 * pad + 1, (2, b)).to(frames.device)  # [2, B] row, column offsets
    rows = (offsets[0][:, None] + torch.arange(h, device=frames.device))[:, :, None]  # [B, H, 1]
    cols = (offsets[1][:, None] + torch.arange(w, device=frames.device))[:, None, :]  # [B, 1, W]
    crop = padded[torch.arange(b, device=frames.device)[:, None, None], :, rows, cols]  # [B, H, W, S*C]
    return crop.permute(0, 3, 1, 2).reshape(b, s, c, h, w).to(frames.dtype)


def augment(frames: Tensor, kind: Augmentation) -> Tensor:
    """Frames [B, S, 3, 64, 64] augmented as ``kind`` says; MinAtar planes and observation vectors never are
    (a 4-pixel shift of a 10 x 10 board would move objects across it)."""
    if Augmentation(kind) is Augmentation.none or tuple(frames.shape[2:]) != FRAME_SHAPE:
        return frames
    return random_shift(frames)
