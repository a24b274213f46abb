"""Render rays with a NeRF: sample -> query the field -> weights -> composite.

# Shapes: N rays, S samples per ray, H x W image.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
import torch.nn.functional as F
from torch import Tensor

from ddnerf.rendering.marching import marching_applies, render_marched
from ddnerf.rendering.sampling import points_along_rays, ray_depths, sample_pdf
from ddnerf.rendering.volume import (
    accumulation,
    composite,
    expected_depth,
    over_background,
    weights_from_density,
)

Field = Callable[[Tensor, Tensor], tuple[Tensor, Tensor]]


def query_field(
    field: Field, origins: Tensor, dirs: Tensor, t: Tensor, viewdirs: Tensor | None = None
) -> tuple[Tensor, Tensor]:
    """Evaluate `field` at x = o + t d; returns rgb [N, S, 3] and σ [N, S].

    The field sees the N×S points [N, S, 3] and one direction per ray [N, 1, 3] (`viewdirs`
    when given, else d), which broadcasts over the samples: a field encodes each ray's
    direction once, not once per sample.
    """
    points = points_along_rays(origins, dirs, t)
    view = dirs if viewdirs is None else viewdirs
    return field(points, view[:, None, :])


def perturb_density(sigma: Tensor, std: float, generator: torch.Generator | None) -> Tensor:
    """Training regulariser σ' = relu(σ + ε), ε ~ N(0, std²); identity when std = 0.

    Note:
        The original NeRF adds ε to the density before its ReLU; the field here returns
        σ >= 0 already, so ε is added after it and clipped again.
    """
    if std == 0.0:
        return sigma
    noise = torch.randn(sigma.shape, generator=generator, device=sigma.device, dtype=sigma.dtype)
    return F.relu(sigma + std * noise)


def composite_pass(
    rgb: Tensor, sigma: Tensor, t: Tensor, dirs: Tensor, white_background: bool
) -> dict[str, Tensor]:
    """Weights w [N, S], colour Ĉ [N, 3], depth Σ w t [N] and accumulation Σ w [N] of one pass.

    With a white background, Ĉ ← Ĉ + (1 − Σ w).
    """
    weights = weights_from_density(sigma, t, dirs)
    color = composite(weights, rgb)
    acc = accumulation(weights)
    if white_background:
        color = over_background(color, acc, 1.0)
    return {"rgb": color, "depth": expected_depth(weights, t), "acc": acc, "weights": weights}


def _render_pass(
    field: Field,
    origins: Tensor,
    dirs: Tensor,
    t: Tensor,
    noise_std: float,
    white_background: bool,
    generator: torch.Generator | None,
    viewdirs: Tensor | None,
) -> dict[str, Tensor]:
    """Query the field at depths t and composite the result."""
    rgb, sigma = query_field(field, origins, dirs, t, viewdirs)
    sigma = perturb_density(sigma, noise_std, generator)
    return composite_pass(rgb, sigma, t, dirs, white_background)


def importance_samples(
    t: Tensor,
    weights: Tensor,
    n_samples: int,
    deterministic: bool,
    generator: torch.Generator | None,
) -> Tensor:
    """Hierarchical samples [N, n_samples] drawn from the coarse weights (NeRF §5.2).

    As in the original NeRF code, the bins are the midpoints between consecutive coarse
    samples and carry the weights of the interior samples w_2..w_{S−1}.
    """
    mids = 0.5 * (t[..., 1:] + t[..., :-1])
    return sample_pdf(mids, weights[..., 1:-1], n_samples, deterministic, generator)


def render_rays(
    origins: Tensor,
    dirs: Tensor,
    *,
    field: Field,
    near: float,
    far: float,
    n_samples: int,
    fine_field: Field | None = None,
    n_importance: int = 0,
    perturb: bool = False,
    noise_std: float = 0.0,
    white_background: bool = False,
    generator: torch.Generator | None = None,
    viewdirs: Tensor | None = None,
) -> dict[str, Tensor]:
    """Render N rays o + t d, t in [near, far].

    Coarse pass: ``n_samples`` stratified t (jittered when ``perturb``; spaced for a contracted
    scene when the field contracts space beyond its box, ``sampling.ray_depths``), ``field``,
    w_i = T_i α_i, Ĉ_c = Σ w_i c_i. If ``n_importance`` > 0, that many more depths are drawn
    from the coarse weights, merged and sorted with the coarse ones, and ``fine_field`` (``field``
    when None) is composited at all of them.

    Args:
        origins: ray origins o, [N, 3].
        dirs: ray directions d, [N, 3] (not necessarily unit length; t is in units of d).
        field: ``(points, dirs) -> (rgb, σ)`` of the coarse pass.
        near: start of the ray segment.
        far: end of the ray segment.
        n_samples: stratified samples per ray.
        fine_field: the field of the hierarchical pass.
        n_importance: importance samples per ray of the hierarchical pass; 0: no such pass.
        perturb: jitter the stratified samples; false gives the strata's midpoints and
            deterministic importance samples.
        noise_std: std of the Gaussian noise on σ (training's regulariser; 0 = none).
        white_background: composite onto white, Ĉ + (1 − Σ w).
        generator: source of all randomness; on the device of `origins`.
        viewdirs: [N, 3] directions the field's colour branch sees; default `dirs` (NDC
            rays pass their world-space directions here).

    Returns:
        "rgb" [N, 3], "depth" [N] and "acc" [N] of the final pass, plus "rgb_coarse" [N, 3]
        when the hierarchical pass ran.
    """
    if marching_applies(field, n_importance, noise_std):  # the same result, occupied samples only
        return render_marched(
            field, origins, dirs, n_samples, near, far, white_background, perturb, generator,
            viewdirs, stop_below=getattr(field, "stop_below", 0.0),
        )
    t = ray_depths(field, origins, dirs, near, far, n_samples, perturb=perturb, generator=generator)
    coarse = _render_pass(field, origins, dirs, t, noise_std, white_background, generator, viewdirs)
    if n_importance == 0:
        return {k: coarse[k] for k in ("rgb", "depth", "acc")}
    t_fine = importance_samples(t, coarse["weights"], n_importance, not perturb, generator)
    t_all, _ = torch.sort(torch.cat((t, t_fine), dim=-1), dim=-1)
    fine = _render_pass(
        fine_field or field, origins, dirs, t_all, noise_std, white_background, generator,
        viewdirs,
    )
    return {
        "rgb": fine["rgb"],
        "depth": fine["depth"],
        "acc": fine["acc"],
        "rgb_coarse": coarse["rgb"],
    }


@torch.no_grad()
def render_image(
    origins: Tensor, dirs: Tensor, *, chunk: int, viewdirs: Tensor | None = None, **rendering
) -> dict[str, Tensor]:
    """Render an image, ``chunk`` rays at a time, with ``render_rays``.

    Args:
        origins: ray origins, [H, W, 3].
        dirs: ray directions, [H, W, 3].
        chunk: rays per call of ``render_rays`` (bounds memory, not the result).
        viewdirs: [H, W, 3] directions for the colour branch; default `dirs`.
        **rendering: the keyword arguments of ``render_rays`` (field, near, far, ...).

    Returns:
        The outputs of `render_rays`, each reshaped to [H, W, ...].

    Note:
        Runs under torch.no_grad: the result is not differentiable.
    """
    height, width = origins.shape[:2]
    flat_o, flat_d = origins.reshape(-1, 3), dirs.reshape(-1, 3)
    flat_v = flat_d if viewdirs is None else viewdirs.reshape(-1, 3)
    chunks: dict[str, list[Tensor]] = {}
    for start in range(0, flat_o.shape[0], chunk):
        stop = start + chunk
        out = render_rays(
            flat_o[start:stop], flat_d[start:stop], viewdirs=flat_v[start:stop], **rendering
        )
        for key, value in out.items():
            chunks.setdefault(key, []).append(value)
    return {k: torch.cat(v).reshape(height, width, *v[0].shape[1:]) for k, v in chunks.items()}
