"""nanoGPT-style causal transformer backbone with rotary positions and sliding-window attention.

Pre-LN blocks (as nanoGPT and LightZero's UniZero) with a final LayerNorm; attention goes through
``F.scaled_dot_product_attention`` so CUDA picks the flash / memory-efficient kernels.

Positions are rotary (RoPE, GPT-NeoX layout): a query at position p and a key at position q
interact only through p - q, so keys cached at their own positions stay valid however far a
search path goes. Tokens come two per time step (state at 2t, action at 2t + 1), and every token
attends over the tokens of its own and the ``window_steps - 1`` previous steps: exactly what the
last state or action token of a training sequence of ``window_steps`` steps sees, so no token
ever meets a (query, key, distance) combination that training did not have.

The cache is a caller-owned tensor ``[nlayer, 2, B, S, D]`` (rotated keys and values, before the
head split). A call writes its tokens' K/V at ``[start, start + T)`` and attends over
``[0, start + T)``, either causally within the window (``mask=None``, only with ``start == 0``) or
under an explicit boolean key mask, which is how the search attends over a root context plus a
gathered tree path.

Its Linears are ``PackedLinear``: plain ``nn.Linear`` in training, MKL-packed weights in CPU fp32
inference, where the search multiplies a few rows at a time (``model/packed_linear.py``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from unizero_mt.model.packed_linear import PackedLinear

ROPE_BASE = 10_000.0


@dataclass
class Rotary:
    """cos/sin of every token's rotary angles, shared by all layers of one call."""

    cos: Tensor  # [B or 1, T, 1, head_dim / 2]
    sin: Tensor  # [B or 1, T, 1, head_dim / 2]

    @staticmethod
    def at(positions: Tensor, head_dim: int) -> Rotary:
        """Angles for token positions [T] or [B, T] (long)."""
        if head_dim % 2:
            raise ValueError(f"rotary positions need an even head dim, got {head_dim}")
        inv_freq = ROPE_BASE ** -(torch.arange(0, head_dim, 2, device=positions.device, dtype=torch.float32)
                                  / head_dim)
        pos = positions if positions.dim() == 2 else positions[None]
        angles = pos.float()[..., None, None] * inv_freq  # [B, T, 1, hd/2]
        return Rotary(angles.cos(), angles.sin())

    def take(self, positions: Tensor) -> Rotary:
        """The rows of a table ``Rotary.at(arange(L))`` at positions [B, T]: the same numbers as
        ``Rotary.at(positions)`` (the search builds the table once per session, not twice per expansion)."""
        return Rotary(self.cos[0][positions], self.sin[0][positions])

    def token(self, i: int) -> Rotary:
        """The angles of token ``i`` alone, [B, 1, 1, hd/2]."""
        return Rotary(self.cos[:, i:i + 1], self.sin[:, i:i + 1])

    def apply(self, x: Tensor) -> Tensor:
        """Rotate x [B, T, nh, hd], or queries and keys at once as [B, T, 2, nh, hd], by its tokens' angles."""
        cos, sin = self.cos.to(x.dtype), self.sin.to(x.dtype)
        if x.dim() == 5:
            cos, sin = cos[:, :, None], sin[:, :, None]
        x1, x2 = x.chunk(2, dim=-1)
        return torch.cat([x1 * cos - x2 * sin, x1 * sin + x2 * cos], dim=-1)


def in_window(query_pos: Tensor, key_pos: Tensor, window_steps: int) -> Tensor:
    """Whether keys at positions ``key_pos`` lie in the step window of queries at ``query_pos``
    (broadcast; causality is the caller's): key step > query step - window_steps, step = pos // 2."""
    return key_pos // 2 > query_pos // 2 - window_steps


def window_mask(length: int, window_steps: int, device: torch.device) -> Tensor:
    """Causal step-window mask [T, T] (True = attend) for tokens at positions 0..T-1."""
    i = torch.arange(length, device=device)
    return (i[None, :] <= i[:, None]) & in_window(i[:, None], i[None, :], window_steps)


class CausalSelfAttention(nn.Module):
    def __init__(self, dim: int, nhead: int, dropout: float, window_steps: int):
        super().__init__()
        if dim % nhead:
            raise ValueError(f"nhead={nhead} does not divide dim={dim}")
        self.nhead = nhead
        self.window_steps = window_steps
        self.qkv = PackedLinear(dim, 3 * dim)
        self.proj = PackedLinear(dim, dim)
        self.dropout = dropout
        self.resid_drop = nn.Dropout(dropout)

    def forward(self, x: Tensor, rope: Rotary, cache: Tensor | None = None, start: int = 0,
                mask: Tensor | None = None) -> Tensor:
        """x [B, T, D]; cache [2, B, S, D] of this layer; mask [B, T, start + T] bool (True = attend)."""
        b, t, d = x.shape
        hd = d // self.nhead
        qkv = self.qkv(x).view(b, t, 3, self.nhead, hd)
        q, k = rope.apply(qkv[:, :, :2]).unbind(2)  # [B, T, nh, hd] each, rotated in one pass
        k = k.reshape(b, t, d)
        v = qkv[:, :, 2].reshape(b, t, d)
        if cache is not None:
            cache[0, :, start:start + t] = k
            cache[1, :, start:start + t] = v
            k = cache[0, :, :start + t].to(q.dtype)  # [B, S', D]
            v = cache[1, :, :start + t].to(q.dtype)
        elif start:
            raise ValueError("start > 0 needs a cache")
        if mask is None:
            if start:
                raise ValueError("causal attention (mask=None) needs start == 0")
            if t > 2 * self.window_steps:  # shorter sequences fit the window: plain causal
                mask = window_mask(t, self.window_steps, x.device)[None].expand(b, t, t)
        q = q.transpose(1, 2)
        k, v = (u.view(b, u.shape[1], self.nhead, hd).transpose(1, 2) for u in (k, v))
        y = F.scaled_dot_product_attention(
            q, k, v,
            attn_mask=None if mask is None else mask.unsqueeze(1),  # [B, 1, T, S']
            dropout_p=self.dropout if self.training else 0.0,
            is_causal=mask is None,
        )  # [B, nh, T, hd]
        y = self.proj(y.transpose(1, 2).reshape(b, t, d))
        return self.resid_drop(y) if self.training else y  # eval: no call at all (the search's hot path)


class MLP(nn.Module):
    def __init__(self, dim: int, dropout: float):
        super().__init__()
        self.fc = PackedLinear(dim, 4 * dim)
        self.act = nn.GELU()
        self.proj = PackedLinear(4 * dim, dim)
        self.drop = nn.Dropout(dropout)

    def forward(self, x: Tensor) -> Tensor:
        y = self.proj(self.act(self.fc(x)))
        return self.drop(y) if self.training else y


class Block(nn.Module):
    def __init__(self, dim: int, nhead: int, dropout: float, window_steps: int):
        super().__init__()
        self.ln1 = nn.LayerNorm(dim)
        self.attn = CausalSelfAttention(dim, nhead, dropout, window_steps)
        self.ln2 = nn.LayerNorm(dim)
        self.mlp = MLP(dim, dropout)

    def forward(self, x: Tensor, rope: Rotary, cache: Tensor | None = None, start: int = 0,
                mask: Tensor | None = None) -> Tensor:
        x = x + self.attn(self.ln1(x), rope, cache, start, mask)
        return x + self.mlp(self.ln2(x))


class Transformer(nn.Module):
    def __init__(self, dim: int, nlayer: int, nhead: int, dropout: float, window_steps: int):
        super().__init__()
        self.dim = dim
        self.nlayer = nlayer
        self.head_dim = dim // nhead
        self.window_steps = window_steps
        self.drop = nn.Dropout(dropout)
        self.blocks = nn.ModuleList([Block(dim, nhead, dropout, window_steps) for _ in range(nlayer)])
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

    def forward(self, x: Tensor, positions: Tensor, cache: Tensor | None = None, start: int = 0,
                mask: Tensor | None = None, rope: Rotary | None = None) -> Tensor:
        """Token inputs x [B, T, D] at positions [T] or [B, T] -> final hidden states [B, T, D].

        ``rope``: the positions' angles if already at hand (``Rotary.take`` of a table)."""
        rope = Rotary.at(positions, self.head_dim) if rope is None else rope
        x = self.drop(x) if self.training else x
        for i, block in enumerate(self.blocks):
            x = block(x, rope, None if cache is None else cache[i], start, mask)
        return self.ln_f(x)
