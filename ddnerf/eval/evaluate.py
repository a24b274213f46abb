"""Render held-out test views with one agent's field and score them.

Every agent renders the same test views (they come from all around the scene), so an agent's
score shows how much of the whole scene it knows, including the parts it never saw.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from ddnerf.data import Views
from ddnerf.data.rays import view_rays
from ddnerf.eval.metrics import lpips_metric, psnr, ssim
from ddnerf.models import ModelConfig, NeRF
from ddnerf.rendering import render_image


@dataclass
class EvalResult:
    """Mean scores over the test views, and the per-view PSNR."""

    psnr: float
    ssim: float
    lpips: float | None
    per_view_psnr: dict[str, float] = field(default_factory=dict)


def render_views(model: NeRF, cfg: ModelConfig, views: Views, white_background: bool) -> np.ndarray:
    """Renders every view of ``views``; returns float32 [N, H, W, 3] in [0, 1]."""
    out = []
    model.eval()
    for n in range(len(views)):
        rays = view_rays(views, n)
        img = render_image(
            rays.origins, rays.dirs, model, cfg, views.near, views.far, white_background,
            rays.viewdirs,
        )["rgb"]  # fmt: skip
        out.append(img.clamp(0, 1).numpy())
    model.train()
    return np.stack(out).astype(np.float32)


def evaluate(
    model: NeRF,
    cfg: ModelConfig,
    views: Views,
    white_background: bool,
    save_dir: Path | None = None,
    with_lpips: bool = True,
) -> EvalResult:
    """Scores ``model`` on ``views``; writes ``<save_dir>/<name>.png`` renders when given."""
    preds = render_views(model, cfg, views, white_background)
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
    )


def save_images(folder: Path, names: list[str], images: np.ndarray) -> None:
    """Writes float [N, H, W, 3] images in [0, 1] as 8-bit PNGs named after the views."""
    folder.mkdir(parents=True, exist_ok=True)
    for name, img in zip(names, images):
        bgr = cv2.cvtColor((np.clip(img, 0, 1) * 255 + 0.5).astype(np.uint8), cv2.COLOR_RGB2BGR)
        cv2.imwrite(str(folder / f"{Path(name).name}.png"), bgr)
