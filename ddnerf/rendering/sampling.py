"""Where to sample along rays: stratified samples, samples spaced for a contracted scene, and
hierarchical (importance) samples.

# Shapes: N rays, S samples per ray, M bins of a piecewise-constant pdf, K new samples.
"""

from __future__ import annotations

import torch
from torch import Tensor


def stratified_samples(
    near: float | Tensor,
    far: float | Tensor,
    n_samples: int,
    *,
    n_rays: int | None = None,
    perturb: bool = False,
    generator: torch.Generator | None = None,
    device: torch.device | str | None = None,
    dtype: torch.dtype | None = None,
) -> Tensor:
    """Stratified depths t [N, S] in [near, far] (NeRF paper, equation 2).

    t_i ~ U[t_n + (i−1)/S (t_f − t_n), t_n + i/S (t_f − t_n)] for i = 1..S when `perturb`,
    otherwise the midpoint of each stratum, t_i = t_n + (i − 1/2)/S (t_f − t_n).
    Each row is sorted because each sample stays in its own stratum.

    Args:
        near: t_n, start of the ray segment: one number for every ray, or [N] one per ray.
        far: t_f, end of the ray segment (> near), a number or [N].
        n_samples: S (>= 1).
        n_rays: N, when near and far are numbers.
        perturb: draw uniformly in each stratum instead of taking its midpoint.
        generator: source of the jitter; must live on `device`.
        device: device of the result, when near and far are numbers (else theirs).
        dtype: dtype of the result, when near and far are numbers (default: torch's default
            float dtype; else theirs).
    """
    if n_samples < 1:
        raise ValueError(f"n_samples must be >= 1, got {n_samples!r}")
    per_ray = isinstance(near, Tensor)
    if per_ray:
        near, far = near[:, None], far[:, None]
        n_rays, device, dtype = near.shape[0], near.device, near.dtype
    elif not far > near:
        raise ValueError(f"far must exceed near, got near={near!r}, far={far!r}")
    step = (far - near) / n_samples
    lower = near + step * torch.arange(n_samples, device=device, dtype=dtype)
    if perturb:
        u = torch.rand(n_rays, n_samples, generator=generator, device=device, dtype=lower.dtype)
    else:
        u = torch.full((n_rays, n_samples), 0.5, device=device, dtype=lower.dtype)
    return lower + step * u


def sample_pdf(
    bins: Tensor,
    weights: Tensor,
    n_samples: int,
    deterministic: bool,
    generator: torch.Generator | None = None,
) -> Tensor:
    """Inverse-transform samples [N, K] of the piecewise-constant pdf given by `weights`.

    pdf_m = w_m / Σ_m' w_m' on bin [b_m, b_{m+1}] (uniform when a ray has Σ w = 0),
    CDF_0 = 0, CDF_m = Σ_{m'<=m} pdf_m'. For u ~ U[0, 1) (or u_k = (k + 1/2)/K when
    `deterministic`), find m with CDF_m <= u < CDF_{m+1} and return
    t = b_m + (u − CDF_m) / pdf_m · (b_{m+1} − b_m), the hierarchical sampling of NeRF §5.2.
    Deterministic samples are non-decreasing along each ray; random ones are not sorted.

    Args:
        bins: bin edges b, [N, M + 1], sorted along the last axis.
        weights: non-negative bin weights w, [N, M] (e.g. coarse rendering weights).
        n_samples: K.
        deterministic: use evenly spaced quantiles instead of random u.
        generator: source of u; must live on the device of `bins`.

    Note:
        The result is detached: samples are positions, not functions of the weights.
    """
    bins = bins.detach()
    weights = weights.detach().clamp_min(0.0)
    total = weights.sum(dim=-1, keepdim=True)
    uniform = torch.full_like(weights, 1.0 / weights.shape[-1])
    pdf = torch.where(
        total > 0, weights / total.clamp_min(torch.finfo(weights.dtype).tiny), uniform
    )
    cdf = torch.cat((torch.zeros_like(pdf[..., :1]), torch.cumsum(pdf, dim=-1)), dim=-1)
    cdf = cdf / cdf[..., -1:]  # CDF_M = 1 exactly, so every u < 1 falls inside some bin
    n_rays, n_bins = weights.shape
    if deterministic:
        u = (torch.arange(n_samples, device=bins.device, dtype=bins.dtype) + 0.5) / n_samples
        u = u.expand(n_rays, n_samples).contiguous()
    else:
        u = torch.rand(n_rays, n_samples, generator=generator, device=bins.device, dtype=bins.dtype)
    # Index m of the bin holding u: the last edge with CDF_m <= u; zero-mass bins are skipped
    # because right=True moves past every edge equal to u.
    idx = (torch.searchsorted(cdf, u, right=True) - 1).clamp(0, n_bins - 1)
    cdf_lo = torch.gather(cdf, -1, idx)
    mass = torch.gather(cdf, -1, idx + 1) - cdf_lo
    b_lo = torch.gather(bins, -1, idx)
    b_hi = torch.gather(bins, -1, idx + 1)
    frac = ((u - cdf_lo) / mass.clamp_min(torch.finfo(mass.dtype).tiny)).clamp(0.0, 1.0)
    return b_lo + frac * (b_hi - b_lo)


def points_along_rays(origins: Tensor, dirs: Tensor, t: Tensor) -> Tensor:
    """Sample positions x_i = o + t_i d, [N, S, 3].

    Args:
        origins: ray origins o, [N, 3].
        dirs: ray directions d, [N, 3].
        t: sample depths, [N, S].
    """
    return origins[:, None, :] + t[..., None] * dirs[:, None, :]


def _slabs(origins: Tensor, dirs: Tensor, bounds: Tensor) -> tuple[Tensor, Tensor]:
    """The slab test of the box bounds [2, 3]: t_near = max over axes of the near slab, t_far =
    min over axes of the far slab, each [N]; a ray meets the box where t_near <= t_far."""
    safe = torch.where(dirs.abs() < 1e-12, torch.full_like(dirs, 1e-12), dirs)
    ta, tb = (bounds[0] - origins) / safe, (bounds[1] - origins) / safe
    return torch.minimum(ta, tb).max(dim=-1).values, torch.maximum(ta, tb).min(dim=-1).values


def box_exit(origins: Tensor, dirs: Tensor, bounds: Tensor) -> Tensor:
    """t [N] at which each ray leaves the box bounds [2, 3]; 0 for rays that start outside and
    miss it."""
    t_near, t_far = _slabs(origins, dirs, bounds)
    return torch.where(t_near <= t_far, t_far, torch.zeros_like(t_far)).clamp(min=0.0)


def box_span(origins: Tensor, dirs: Tensor, bounds: Tensor) -> tuple[Tensor, Tensor]:
    """Depths t_in, t_out [N] (≥ 0) at which each ray enters and leaves the box bounds [2, 3];
    for a ray that misses it, both are the depth of its closest approach to the box's centre."""
    t_in, t_out = _slabs(origins, dirs, bounds)
    closest = ((bounds.mean(dim=0) - origins) * dirs).sum(-1) / (dirs * dirs).sum(-1)
    hit = (t_in <= t_out) & (t_out > 0)
    t_in, t_out = torch.where(hit, t_in, closest), torch.where(hit, t_out, closest)
    return t_in.clamp(min=0.0), t_out.clamp(min=0.0)


def warp_depth(t: Tensor, t_in: Tensor, t_out: Tensor, scale: Tensor | float) -> Tensor:
    """g(t): t inside [t_in, t_out]; beyond it ``t_out + h y / (y + h)``, y = t − t_out, and
    before it ``t_in − h y / (y + h)``, y = t_in − t (h = ``scale``). Space outside the box
    along a ray fills at most h on either side, as a contracted scene's space beyond the box
    fills a shell one half-side thick. All arguments broadcast."""
    after, before = (t - t_out).clamp(min=0.0), (t_in - t).clamp(min=0.0)
    return t + scale * after / (after + scale) - after - scale * before / (before + scale) + before


def unwarp_depth(g: Tensor, t_in: Tensor, t_out: Tensor, scale: Tensor | float) -> Tensor:
    """The inverse of `warp_depth`: y = h z / (h − z) for the warped distance z beyond t_out or
    before t_in."""
    after, before = (g - t_out).clamp(min=0.0), (t_in - g).clamp(min=0.0)
    tiny = 1e-6 * scale
    grow_after = scale * after / (scale - after).clamp(min=tiny) - after
    grow_before = scale * before / (scale - before).clamp(min=tiny) - before
    return g + grow_after - grow_before


def contracted_samples(
    origins: Tensor,
    dirs: Tensor,
    near: float,
    far: float,
    n_samples: int,
    bounds: Tensor,
    *,
    perturb: bool = False,
    generator: torch.Generator | None = None,
) -> Tensor:
    """Depths t [N, S] for a scene contracted beyond the box ``bounds`` [2, 3]: stratified in
    g = `warp_depth` (linear in t inside the box, ever sparser away from it), with h the box's
    half-side. The same generator calls as `stratified_samples`."""
    t_in, t_out = (t.clamp(min=near, max=far) for t in box_span(origins, dirs, bounds))
    scale = 0.5 * (bounds[1] - bounds[0]).max()
    lo = warp_depth(torch.full_like(t_in, near), t_in, t_out, scale)
    hi = torch.maximum(warp_depth(torch.full_like(t_in, far), t_in, t_out, scale), lo + 1e-6)
    g = stratified_samples(lo, hi, n_samples, perturb=perturb, generator=generator)
    return unwarp_depth(g, t_in[:, None], t_out[:, None], scale)


def ray_depths(
    field: object,
    origins: Tensor,
    dirs: Tensor,
    near: float,
    far: float,
    n_samples: int,
    *,
    perturb: bool = False,
    generator: torch.Generator | None = None,
) -> Tensor:
    """The first pass's depths [N, S]: `contracted_samples` for a field that contracts space
    beyond its box (``field.contract``, the fast field's), else `stratified_samples`."""
    if getattr(field, "contract", False):
        return contracted_samples(
            origins, dirs, near, far, n_samples, field.bounds, perturb=perturb,
            generator=generator,
        )
    return stratified_samples(
        near, far, n_samples, n_rays=origins.shape[0], perturb=perturb, generator=generator,
        device=origins.device, dtype=origins.dtype,
    )
