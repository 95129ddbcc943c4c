"""Categorical support for value and reward (MuZero appendix F).

Scalars are squashed by the invertible h(x) = sign(x)(sqrt(|x|+1) - 1) + eps*x and then
represented over integer bins -(bins//2)..bins//2, so tasks whose rewards differ by orders of
magnitude share one bounded cross-entropy target.
"""
from __future__ import annotations

import torch
from torch import Tensor


class Support:
    """Scalar <-> categorical conversions over a symmetric integer support."""

    def __init__(self, bins: int = 101, eps: float = 0.001):
        if bins % 2 == 0:
            raise ValueError(f"support bins must be odd, got {bins}")
        self.bins = bins
        self.eps = eps
        self.half = bins // 2

    def values(self, device: torch.device | str | None = None) -> Tensor:
        """The support points as float32 [bins]."""
        return torch.arange(-self.half, self.half + 1, dtype=torch.float32, device=device)

    def transform(self, x: Tensor) -> Tensor:
        """h(x) = sign(x)(sqrt(|x|+1) - 1) + eps*x."""
        x = x.float()
        return torch.sign(x) * (torch.sqrt(x.abs() + 1) - 1) + self.eps * x

    def inverse(self, y: Tensor) -> Tensor:
        """h^-1(y), written as 2(|y|+1+eps) / (sqrt(1+4eps(|y|+1+eps)) + 1) squared minus 1.

        That form is algebraically the textbook ((sqrt(1+4eps(|y|+1+eps)) - 1)/(2eps))^2 - 1
        without its cancellation, so float32 round trips stay accurate near 0.
        """
        y = y.float()
        a = y.abs() + 1 + self.eps
        s = 2 * a / (torch.sqrt(1 + 4 * self.eps * a) + 1)
        return torch.sign(y) * (s * s - 1)

    def two_hot(self, x: Tensor) -> Tensor:
        """Raw scalars [...] -> two-hot probabilities [..., bins] of h(x), clipped to the support."""
        y = self.transform(x).clamp(-self.half, self.half)
        low = torch.nan_to_num(y, nan=0.0).floor()  # a NaN input yields NaN weights, not a bad index
        p_high = (y - low).unsqueeze(-1)  # [..., 1]
        i_low = (low.long() + self.half).unsqueeze(-1)  # [..., 1]
        i_high = (i_low + 1).clamp(max=self.bins - 1)
        out = torch.zeros(*y.shape, self.bins, dtype=torch.float32, device=y.device)
        out.scatter_add_(-1, i_low, 1 - p_high)
        out.scatter_add_(-1, i_high, p_high)
        return out

    def to_scalar(self, logits: Tensor) -> Tensor:
        """Logits [..., bins] -> raw scalars [...]: softmax expectation over the support, then h^-1.

        The expectation is a product and a sum, not a matmul, so autocast leaves it in float32: a bf16
        matmul would put errors of up to ~0.6 into every value and reward the search reads."""
        probs = logits.float().softmax(-1)
        return self.inverse((probs * self.values(logits.device)).sum(-1))
