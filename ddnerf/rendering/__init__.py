"""Sampling along rays and volume rendering (pure functions; no distributed code)."""

from ddnerf.rendering.render import (
    composite_pass,
    importance_samples,
    perturb_density,
    query_field,
    render_image,
    render_rays,
)
from ddnerf.rendering.sampling import points_along_rays, sample_pdf, stratified_samples
from ddnerf.rendering.volume import (
    accumulation,
    alphas,
    composite,
    deltas,
    expected_depth,
    over_background,
    transmittance,
    weights_from_density,
)

__all__ = [
    "accumulation",
    "alphas",
    "composite",
    "composite_pass",
    "deltas",
    "expected_depth",
    "importance_samples",
    "over_background",
    "perturb_density",
    "points_along_rays",
    "query_field",
    "render_image",
    "render_rays",
    "sample_pdf",
    "stratified_samples",
    "transmittance",
    "weights_from_density",
]
