"""Volume rendering quadrature (NeRF paper, equation 3), one formula per function.

# Shapes: N rays, S samples per ray, C channels of the composited quantity.
"""

from __future__ import annotations

import torch
from torch import Tensor

LAST_DELTA = 1e10
"""δ_S of the last sample: the segment behind it is treated as infinitely long."""


def deltas(t: Tensor, dirs: Tensor) -> Tensor:
    """Segment lengths δ_i = (t_{i+1} − t_i)·||d|| for i < S, and δ_S = 1e10, [N, S].

    Multiplying by ||d|| turns depth steps into metric lengths when d is not unit-length.

    Args:
        t: sorted sample depths, [N, S].
        dirs: ray directions d, [N, 3].
    """
    steps = (t[..., 1:] - t[..., :-1]) * torch.linalg.vector_norm(dirs, dim=-1, keepdim=True)
    return torch.cat((steps, torch.full_like(t[..., :1], LAST_DELTA)), dim=-1)


def alphas(sigma: Tensor, delta: Tensor) -> Tensor:
    """Opacity of each segment, α_i = 1 − exp(−σ_i δ_i), [N, S]."""
    return -torch.expm1(-sigma * delta)


def transmittance(alpha: Tensor) -> Tensor:
    """Light reaching sample i, T_i = Π_{j<i} (1 − α_j), with T_1 = 1, [N, S].

    An exclusive cumulative product of 1 − α along the last axis.
    """
    shifted = torch.cat((torch.ones_like(alpha[..., :1]), 1.0 - alpha[..., :-1]), dim=-1)
    return torch.cumprod(shifted, dim=-1)


def weights_from_density(sigma: Tensor, t: Tensor, dirs: Tensor) -> Tensor:
    """Compositing weights w_i = T_i (1 − exp(−σ_i δ_i)), [N, S].

    Args:
        sigma: densities σ >= 0 at the samples, [N, S].
        t: sorted sample depths, [N, S].
        dirs: ray directions d, [N, 3].
    """
    alpha = alphas(sigma, deltas(t, dirs))
    return transmittance(alpha) * alpha


def composite(weights: Tensor, values: Tensor) -> Tensor:
    """Expected value along each ray, Ĉ = Σ_i w_i c_i, [N, C] from w [N, S] and c [N, S, C]."""
    return torch.einsum("ns,nsc->nc", weights, values)


def expected_depth(weights: Tensor, t: Tensor) -> Tensor:
    """Depth map D̂ = Σ_i w_i t_i, [N] (not normalised by the accumulation)."""
    return (weights * t).sum(dim=-1)


def accumulation(weights: Tensor) -> Tensor:
    """Opacity of the whole ray, A = Σ_i w_i = 1 − T_{S+1}, [N]."""
    return weights.sum(dim=-1)


def over_background(rgb: Tensor, acc: Tensor, background: float | Tensor) -> Tensor:
    """Composite onto a background colour b: Ĉ + (1 − A) b, [N, 3].

    Args:
        rgb: composited colour Ĉ, [N, 3].
        acc: accumulation A, [N].
        background: a grey level or an RGB colour [3] (1.0 = white, as in Blender scenes).
    """
    return rgb + (1.0 - acc)[..., None] * background
