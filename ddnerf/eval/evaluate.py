"""Render held-out test views with one agent's field and score them.

Every agent renders the same test views (they come from all around the scene), so an agent's
score shows how much of the whole scene it knows, including the parts it never saw.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from torch import Tensor

from ddnerf.data import Views
from ddnerf.data.rays import view_rays
from ddnerf.eval.metrics import lpips_metric, psnr, ssim
from ddnerf.io import write_png


@dataclass
class EvalResult:
    """Mean scores over the test views, and the per-view PSNR."""

    psnr: float
    ssim: float
    lpips: float | None
    per_view_psnr: dict[str, float] = field(default_factory=dict)
    images: np.ndarray | None = None  # the renders, float32 [N, H, W, 3]


Renderer = Callable[[Tensor, Tensor, Tensor], Tensor]
"""``(origins, dirs, viewdirs) -> rgb``: one view's colour [H, W, 3] from its rays [H, W, 3]."""


def render_views(render: Renderer, views: Views) -> np.ndarray:
    """Renders every view of ``views``; returns float32 [N, H, W, 3] in [0, 1]."""
    out = []
    for n in range(len(views)):
        rays = view_rays(views, n)
        img = render(rays.origins, rays.dirs, rays.viewdirs)
        out.append(img.clamp(0, 1).numpy())
    return np.stack(out).astype(np.float32)


def evaluate(
    render: Renderer, views: Views, save_dir: Path | None = None, with_lpips: bool = True
) -> EvalResult:
    """Scores the renders of ``views``; writes ``<save_dir>/<name>.png`` when given."""
    preds = render_views(render, views)
    lpips_fn = lpips_metric()[0] if with_lpips else None
    per_view = {n: psnr(p, g) for n, p, g in zip(views.names, preds, views.images)}
    ssims = [ssim(p, g) for p, g in zip(preds, views.images)]
    lp = None
    if lpips_fn is not None:
        lp = float(np.mean([lpips_fn(p, g) for p, g in zip(preds, views.images)]))
    if save_dir is not None:
        save_images(save_dir, views.names, preds)
    return EvalResult(
        psnr=float(np.mean(list(per_view.values()))),
        ssim=float(np.mean(ssims)),
        lpips=lp,
        per_view_psnr=per_view,
        images=preds,
    )


def save_images(folder: Path, names: list[str], images: np.ndarray) -> None:
    """Writes float [N, H, W, 3] images in [0, 1] as 8-bit PNGs named after the views."""
    folder.mkdir(parents=True, exist_ok=True)
    for name, img in zip(names, images):
        bgr = cv2.cvtColor((np.clip(img, 0, 1) * 255 + 0.5).astype(np.uint8), cv2.COLOR_RGB2BGR)
        write_png(folder / f"{Path(name).name}.png", bgr)
