"""Frequency (positional) encoding of points and view directions.

# Shapes: D input dimension (3 for points and directions), E octaves.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn


class PositionalEncoding(nn.Module):
    """γ(x) = (x, sin(2^0 x), cos(2^0 x), ..., sin(2^{E-1} x), cos(2^{E-1} x)).

    As in the original NeRF code the frequencies are 2^k without the π factor of the
    paper's equation 4; with scenes inside roughly [-1.5, 1.5]^3 this keeps the lowest
    octave below one period. Each sin/cos term is applied to all D coordinates, so the
    layout of the last axis is [x (D), sin(2^0 x) (D), cos(2^0 x) (D), sin(2^1 x) (D), ...].

    Args:
        num_freqs: number of octaves E (>= 0; 0 with include_input gives the identity).
        include_input: put x itself in front of the sinusoids.
    """

    def __init__(self, num_freqs: int, include_input: bool = True) -> None:
        super().__init__()
        if num_freqs < 0:
            raise ValueError(f"num_freqs must be >= 0, got {num_freqs!r}")
        if num_freqs == 0 and not include_input:
            raise ValueError("PositionalEncoding with num_freqs=0 and include_input=False is empty")
        self.num_freqs = num_freqs
        self.include_input = include_input
        # Not persistent: a constant of the architecture, not state to save or exchange.
        self.register_buffer("freqs", 2.0 ** torch.arange(num_freqs), persistent=False)
        self.window: Tensor | None = None
        """Weights [E] of the octaves (BARF's coarse-to-fine window while poses are refined,
        ``models.poses.coarse_to_fine_weights``); None: every octave at weight 1."""

    def out_dim(self, in_dim: int = 3) -> int:
        """Width of γ(x) for inputs with `in_dim` coordinates: D (if included) + 2 E D."""
        return in_dim * (int(self.include_input) + 2 * self.num_freqs)

    def forward(self, x: Tensor) -> Tensor:
        """Encode `x` [..., D] into [..., out_dim(D)]."""
        scaled = x[..., None, :] * self.freqs.to(x.dtype)[:, None]  # [..., E, D]
        sincos = torch.stack((torch.sin(scaled), torch.cos(scaled)), dim=-2)  # [..., E, 2, D]
        if self.window is not None:
            sincos = sincos * self.window.to(sincos)[:, None, None]
        parts = [sincos.flatten(-3)]
        if self.include_input:
            parts.insert(0, x)
        return torch.cat(parts, dim=-1)
