"""Rendering a field with an occupancy grid on its occupied samples only (packed rays).

The dense renderer (`render.render_rays`) evaluates a skipping field on all N·S samples and
composites [N, S] arrays in which the skipped samples carry σ = 0. Here only the M occupied
samples are kept, in (ray, sample) order, and the quadrature runs on that packed list:

    τ_k = σ_k δ_k,  T_k = exp(−Σ_{j<k, same ray} τ_j),  w_k = T_k (1 − e^{−τ_k}),
    Ĉ(r) = Σ_{k ∈ r} w_k c_k,  D̂(r) = Σ_{k ∈ r} w_k t_k,  A(r) = Σ_{k ∈ r} w_k.

A skipped sample has τ = 0, so leaving it out changes no T, no w and no sum: the result equals
the dense renderer's (to rounding; `exp` of a sum instead of a product of 1 − α). The
per-ray exclusive sum is one cumulative sum over the packed list minus its value at the ray's
first sample, in float64 and with τ capped at `TAU_CAP` so that the running sum over all rays
stays exact enough (e^{−TAU_CAP} is far below float32's resolution: the cap changes nothing
visible).

Early stopping (``stop_below > 0``): a first, gradient-free pass computes σ at the packed
samples and drops those whose transmittance is below the threshold (hidden behind an opaque
surface) before the field is queried for real (the fast field's ``model.stop_below``). It
trades a second density pass for fewer colour and backward evaluations, which pays only when
many occupied samples lie behind surfaces.

# Shapes: N rays, S samples per ray, M kept samples
"""

from __future__ import annotations

import torch
from torch import Tensor

from ddnerf.rendering.sampling import points_along_rays, ray_depths
from ddnerf.rendering.volume import deltas, over_background

TAU_CAP = 60.0
"""Largest optical depth of one sample inside the running sums: e^{−60} ≈ 1e−26."""


def marching_applies(field: object, n_fine: int, noise_std: float) -> bool:
    """Whether a pass can be packed: a single pass (no hierarchical samples) of a field that
    skips samples with its occupancy grid and asks for it (`FastField` with ``march``), and
    no density noise (noise would give skipped samples density)."""
    return n_fine == 0 and noise_std == 0.0 and getattr(field, "march", False)


def segment_exclusive_sum(values: Tensor, ray: Tensor, n_rays: int) -> Tensor:
    """Σ_{j<k, ray_j = ray_k} v_j for values [M] sorted by ray index ray [M] (non-decreasing).

    One cumulative sum in float64 minus its value just before each ray's first entry.
    """
    total = torch.cumsum(values.double(), 0)
    exclusive = total - values.double()
    counts = torch.bincount(ray, minlength=n_rays)
    first = torch.cumsum(counts, 0) - counts  # index of each ray's first entry
    return (exclusive - exclusive[first[ray]]).to(values.dtype)


def packed_composite(
    sigma: Tensor,
    rgb: Tensor,
    t: Tensor,
    delta: Tensor,
    ray: Tensor,
    n_rays: int,
    white_background: bool,
) -> dict[str, Tensor]:
    """Ĉ [N, 3], D̂ [N] and A [N] of packed samples (σ, c, t, δ [M] and their rays [M])."""
    tau = sigma * delta
    trans = torch.exp(-segment_exclusive_sum(tau.clamp(max=TAU_CAP), ray, n_rays))
    weights = trans * -torch.expm1(-tau)
    zeros = sigma.new_zeros(n_rays)
    color = sigma.new_zeros(n_rays, 3).index_add(0, ray, weights[:, None] * rgb)
    acc = zeros.index_add(0, ray, weights)
    if white_background:
        color = over_background(color, acc, 1.0)
    return {"rgb": color, "depth": zeros.index_add(0, ray, weights * t), "acc": acc}


def visible(
    field, points: Tensor, delta: Tensor, ray: Tensor, n_rays: int, stop_below: float
) -> Tensor:  # noqa: ANN001
    """Mask [M] of packed samples whose transmittance is at least `stop_below` (no gradient)."""
    with torch.no_grad():
        tau = field.density(points) * delta
        trans = torch.exp(-segment_exclusive_sum(tau.clamp(max=TAU_CAP), ray, n_rays))
    return trans >= stop_below


def render_marched(
    field,  # noqa: ANN001
    origins: Tensor,
    dirs: Tensor,
    n_samples: int,
    near: float,
    far: float,
    white_background: bool,
    perturb: bool,
    generator: torch.Generator | None = None,
    viewdirs: Tensor | None = None,
    stop_below: float = 0.0,
) -> dict[str, Tensor]:
    """One pass of `n_samples` stratified samples per ray, composited over the occupied ones.

    Draws the same depths as `render.render_rays` (same generator calls), so for the same
    generator state the two give the same "rgb", "depth" and "acc" [N, ...] (with
    ``stop_below = 0``).

    Args:
        field: a field with ``occupied(points)`` and ``packed(points, ray, dirs)``
            (`FastField`).
        origins, dirs: rays o + t d, [N, 3].
        n_samples: S.
        near, far: the ray segment.
        white_background: composite onto white.
        perturb: jitter the samples within their strata.
        generator: source of the jitter.
        viewdirs: [N, 3] directions the colour branch sees; default `dirs`.
        stop_below: drop samples with transmittance below this (0: keep all).
    """
    n_rays = origins.shape[0]
    t = ray_depths(
        field, origins, dirs, near, far, n_samples, perturb=perturb, generator=generator
    )
    points = points_along_rays(origins, dirs, t).reshape(-1, 3)
    keep = field.occupied(points).nonzero().squeeze(-1)
    ray = keep // n_samples
    points, t_kept = points[keep], t.reshape(-1)[keep]
    delta = deltas(t, dirs).reshape(-1)[keep]
    if stop_below > 0.0 and keep.numel():
        seen = visible(field, points, delta, ray, n_rays, stop_below).nonzero().squeeze(-1)
        points, t_kept, delta, ray = points[seen], t_kept[seen], delta[seen], ray[seen]
    view = dirs if viewdirs is None else viewdirs
    rgb, sigma = field.packed(points, ray, view)
    return packed_composite(sigma, rgb, t_kept, delta, ray, n_rays, white_background)
