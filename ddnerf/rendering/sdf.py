"""Rendering a signed-distance field along rays, and the RGB-D mapping losses.

# Shapes: B rays, S samples per ray.

Rays are ``o + t d`` with ``d``'s camera-frame z component −1, so t is the z-depth and a
measured depth D is directly a ray parameter. Training samples lie uniformly along each ray in
front of its measured surface plus densely around it (``depth_guided_samples``); the field's
signed distance ŝ (in units of the truncation distance τ) is turned into rendering weights that
peak at its first zero crossing (``sdf_weights``), and four losses compare the result with the
measurement (``rgbd_losses``). Evaluation finds the first zero crossing along each ray directly
(``surface_render``).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from ddnerf.rendering.sampling import box_exit, stratified_samples

SHARPNESS = 0.1
"""β of ``sdf_weights``: the bell's width in units of τ (Co-SLAM's value)."""


def depth_guided_samples(
    depth: Tensor,
    near: float,
    truncation: float,
    n_uniform: int,
    n_surface: int,
    generator: torch.Generator | None,
) -> Tensor:
    """Sorted sample depths [B, n_uniform + n_surface] for rays with measured depth D [B] > 0.

    ``n_uniform`` stratified in [near, D + τ] (free space and the surface band) and ``n_surface``
    stratified in [D − τ, D + τ] (the band, where the SDF loss has the most to say).
    """
    lo = torch.full_like(depth, near)
    hi = torch.maximum(depth + truncation, lo + truncation)
    jitter = {"perturb": generator is not None, "generator": generator}  # else the midpoints
    uniform = stratified_samples(lo, hi, n_uniform, **jitter)
    band = stratified_samples(
        (depth - truncation).clamp(min=near), depth + truncation, n_surface, **jitter
    )
    return torch.sort(torch.cat((uniform, band), dim=-1), dim=-1).values


def first_crossing(s: Tensor) -> tuple[Tensor, Tensor]:
    """(index i [B] of the first sample with ŝ_i > 0 ≥ ŝ_{i+1}, whether there is one [B])."""
    crossing = (s[:, :-1] > 0) & (s[:, 1:] <= 0)
    return crossing.to(torch.uint8).argmax(dim=-1), crossing.any(dim=-1)


def sdf_weights(s: Tensor, t: Tensor, truncation: float) -> Tensor:
    """Rendering weights [B, S] from ŝ [B, S] at sorted depths t [B, S].

    ``w_i = σ(ŝ_i/β) σ(−ŝ_i/β)``, a bell around the zero level of width β τ, kept only up to τ
    behind the first zero crossing (t_i < t_c + τ, so surfaces behind the first one do not
    count), then normalised to sum to 1 along the ray (Co-SLAM's weights). Without a crossing
    every sample is kept.
    """
    w = torch.sigmoid(s / SHARPNESS) * torch.sigmoid(-s / SHARPNESS)
    i, found = first_crossing(s.detach())
    t_c = torch.where(found, t.gather(1, i[:, None]).squeeze(1), t[:, -1])
    w = w * (t < t_c[:, None] + truncation)
    return w / (w.sum(dim=-1, keepdim=True) + 1e-8)


@dataclass
class RGBDLossWeights:
    """Weights of the four RGB-D losses (``model.w_*``)."""

    color: float
    depth: float
    sdf: float
    free: float


def rgbd_losses(
    s: Tensor, rgb_samples: Tensor, t: Tensor, rgb: Tensor, depth: Tensor, truncation: float
) -> dict[str, Tensor]:
    """The four losses of a batch of rays with measured colour rgb [B, 3] and depth D [B] > 0.

    With weights w (``sdf_weights``), ĉ = Σ w_i c_i and D̂ = Σ w_i t_i:

    - colour: mean |ĉ − c|²;
    - depth: mean (D̂ − D)² (scene units²);
    - sdf: over samples inside the band |t_i − D| ≤ τ, mean (ŝ_i − (D − t_i)/τ)²: the distance
      to the measured surface along the ray, a good proxy of the true distance near it;
    - free: over samples in front of the band (t_i < D − τ), mean (ŝ_i − 1)²: free space is at
      least τ away from a surface.
    """
    w = sdf_weights(s, t, truncation)
    color = ((w[..., None] * rgb_samples).sum(1) - rgb).square().mean()
    depth_loss = ((w * t).sum(1) - depth).square().mean()
    gap = depth[:, None] - t
    band = gap.abs() <= truncation
    front = gap > truncation
    return {
        "color": color,
        "depth": depth_loss,
        "sdf": _masked_mean((s - gap / truncation).square(), band),
        "free": _masked_mean((s - 1.0).square(), front),
    }


def _masked_mean(x: Tensor, mask: Tensor) -> Tensor:
    return (x * mask).sum() / mask.sum().clamp(min=1)


def total_loss(losses: dict[str, Tensor], weights: RGBDLossWeights) -> Tensor:
    """``w_c L_colour + w_d L_depth + w_s L_sdf + w_f L_free``."""
    return (
        weights.color * losses["color"]
        + weights.depth * losses["depth"]
        + weights.sdf * losses["sdf"]
        + weights.free * losses["free"]
    )


@torch.no_grad()
def surface_render(
    field,
    origins: Tensor,
    dirs: Tensor,
    near: float,
    far: float,
    samples: int,
    chunk: int,
    bounds: Tensor | None = None,
    segment: int = 16,
) -> tuple[Tensor, Tensor]:
    """Depth [B] and colour [B, 3] of the first surface along each ray (evaluation).

    ``field(x)`` gives (ŝ, rgb) and ``field.distance(x)`` ŝ alone (as ``SDFField``). ŝ is
    evaluated at ``samples`` evenly spaced depths in [near, far], far shortened to where
    the ray leaves the box ``bounds`` [2, 3] when given (the field is only defined there);
    at the first crossing
    ŝ_i > 0 ≥ ŝ_{i+1} the depth is interpolated linearly, t* = t_i + ŝ_i (t_{i+1} − t_i) /
    (ŝ_i − ŝ_{i+1}), and the colour is the field's there. Rays without a crossing get depth 0
    and colour 0 (like a pixel that measured nothing).

    The samples are taken ``segment`` at a time from near to far, and a ray that has crossed
    stops being sampled: the same answer as sampling every depth, for the samples up to the
    first surface.
    """
    depth_out, rgb_out = [], []
    for o, d in zip(origins.split(chunk), dirs.split(chunk)):
        lo = torch.full((o.shape[0],), near, dtype=o.dtype, device=o.device)
        hi = torch.full_like(lo, far)
        if bounds is not None:
            hi = torch.maximum(torch.minimum(hi, box_exit(o, d, bounds)), lo + 1e-6)
        t = stratified_samples(lo, hi, samples)
        t_star = torch.zeros_like(lo)
        found = torch.zeros_like(lo, dtype=torch.bool)
        rays = torch.arange(len(lo), device=o.device)  # those with no crossing yet
        for start in range(0, samples - 1, segment):
            ts = t[rays, start : start + segment + 1]  # one sample shared with the next
            s = field.distance(o[rays, None, :] + ts[..., None] * d[rays, None, :])
            i, hit = first_crossing(s)
            s0, s1 = s.gather(1, i[:, None])[:, 0], s.gather(1, i[:, None] + 1)[:, 0]
            t0, t1 = ts.gather(1, i[:, None])[:, 0], ts.gather(1, i[:, None] + 1)[:, 0]
            crossed = rays[hit]
            t_star[crossed] = (t0 + s0 * (t1 - t0) / (s0 - s1).clamp(min=1e-12))[hit]
            found[crossed] = True
            rays = rays[~hit]
            if not len(rays):
                break
        rgb = field(o + t_star[:, None] * d)[1] * found[:, None]
        depth_out.append(t_star)
        rgb_out.append(rgb)
    return torch.cat(depth_out), torch.cat(rgb_out)
