"""nanoGPT-style causal transformer backbone with an optional external KV cache.

Pre-LN blocks (as nanoGPT and LightZero's UniZero) with a final LayerNorm; attention goes through
``F.scaled_dot_product_attention`` so CUDA picks the flash / memory-efficient kernels.

The cache is a caller-owned tensor ``[nlayer, 2, B, S, D]`` (keys and values before the head
split). A call writes its tokens' K/V at ``[start, start + T)`` and attends over ``[0, start + T)``,
either causally (``mask=None``, only with ``start == 0``) or under an explicit boolean key mask,
which is how the search attends over a root context plus a gathered tree path.
"""
from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn


class CausalSelfAttention(nn.Module):
    def __init__(self, dim: int, nhead: int, dropout: float):
        super().__init__()
        if dim % nhead:
            raise ValueError(f"nhead={nhead} does not divide dim={dim}")
        self.nhead = nhead
        self.qkv = nn.Linear(dim, 3 * dim)
        self.proj = nn.Linear(dim, dim)
        self.dropout = dropout
        self.resid_drop = nn.Dropout(dropout)

    def forward(self, x: Tensor, cache: Tensor | None = None, start: int = 0, mask: Tensor | None = None) -> Tensor:
        """x [B, T, D]; cache [2, B, S, D] of this layer; mask [B, T, start + T] bool (True = attend)."""
        b, t, d = x.shape
        q, k, v = self.qkv(x).split(d, dim=2)  # [B, T, D] each
        if cache is not None:
            cache[0, :, start:start + t] = k
            cache[1, :, start:start + t] = v
            k = cache[0, :, :start + t].to(q.dtype)  # [B, S', D]
            v = cache[1, :, :start + t].to(q.dtype)
        elif start:
            raise ValueError("start > 0 needs a cache")
        if mask is None and start:
            raise ValueError("causal attention (mask=None) needs start == 0")
        q, k, v = (u.view(b, u.shape[1], self.nhead, d // self.nhead).transpose(1, 2) for u in (q, k, v))
        y = F.scaled_dot_product_attention(
            q, k, v,
            attn_mask=None if mask is None else mask.unsqueeze(1),  # [B, 1, T, S']
            dropout_p=self.dropout if self.training else 0.0,
            is_causal=mask is None,
        )  # [B, nh, T, hd]
        return self.resid_drop(self.proj(y.transpose(1, 2).reshape(b, t, d)))


class MLP(nn.Module):
    def __init__(self, dim: int, dropout: float):
        super().__init__()
        self.fc = nn.Linear(dim, 4 * dim)
        self.act = nn.GELU()
        self.proj = nn.Linear(4 * dim, dim)
        self.drop = nn.Dropout(dropout)

    def forward(self, x: Tensor) -> Tensor:
        return self.drop(self.proj(self.act(self.fc(x))))


class Block(nn.Module):
    def __init__(self, dim: int, nhead: int, dropout: float):
        super().__init__()
        self.ln1 = nn.LayerNorm(dim)
        self.attn = CausalSelfAttention(dim, nhead, dropout)
        self.ln2 = nn.LayerNorm(dim)
        self.mlp = MLP(dim, dropout)

    def forward(self, x: Tensor, cache: Tensor | None = None, start: int = 0, mask: Tensor | None = None) -> Tensor:
        x = x + self.attn(self.ln1(x), cache, start, mask)
        return x + self.mlp(self.ln2(x))


class Transformer(nn.Module):
    def __init__(self, dim: int, nlayer: int, nhead: int, dropout: float):
        super().__init__()
        self.dim = dim
        self.nlayer = nlayer
        self.drop = nn.Dropout(dropout)
        self.blocks = nn.ModuleList([Block(dim, nhead, dropout) for _ in range(nlayer)])
        self.ln_f = nn.LayerNorm(dim)
        self.apply(self._init_weights)
        for name, p in self.named_parameters():
            if name.endswith("proj.weight"):  # nanoGPT: residual projections scaled by depth
                nn.init.normal_(p, mean=0.0, std=0.02 / math.sqrt(2 * nlayer))

    @staticmethod
    def _init_weights(module: nn.Module) -> None:
        if isinstance(module, nn.Linear):
            nn.init.normal_(module.weight, mean=0.0, std=0.02)
            nn.init.zeros_(module.bias)

    def new_cache(self, batch: int, length: int, device: torch.device, dtype: torch.dtype) -> Tensor:
        """A zeroed cache [nlayer, 2, B, S, D]; zeros (not empty) so masked slots never hold NaN."""
        return torch.zeros(self.nlayer, 2, batch, length, self.dim, device=device, dtype=dtype)

    def forward(self, x: Tensor, cache: Tensor | None = None, start: int = 0, mask: Tensor | None = None) -> Tensor:
        """Token inputs x [B, T, D] (embeddings + positions) -> final hidden states [B, T, D]."""
        x = self.drop(x)
        for i, block in enumerate(self.blocks):
            x = block(x, None if cache is None else cache[i], start, mask)
        return self.ln_f(x)
