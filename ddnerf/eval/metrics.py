"""Image metrics and the consensus distance.

# Shapes: H, W image size; P flat parameters
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path

import numpy as np
from skimage.metrics import structural_similarity

# LPIPS needs two sets of weights: its own linear heads (shipped inside the `lpips` package) and
# an ImageNet AlexNet backbone that torchvision downloads on first use. Nothing is downloaded at
# run time: the backbone must already be in torch.hub's cache.
_ALEXNET_FILE = "alexnet-owt-7be5be79.pth"


def psnr(pred: np.ndarray, gt: np.ndarray) -> float:
    """``PSNR = −10 log10(mean((pred − gt)²))`` for images in [0, 1] ([H, W, 3])."""
    mse = float(np.mean((pred.astype(np.float64) - gt.astype(np.float64)) ** 2))
    return math.inf if mse == 0.0 else -10.0 * math.log10(mse)


def ssim(pred: np.ndarray, gt: np.ndarray) -> float:
    """Structural similarity (scikit-image, Gaussian-free 7×7 windows, channels averaged)."""
    return float(structural_similarity(gt, pred, channel_axis=-1, data_range=1.0))


def lpips_metric() -> tuple[Callable[[np.ndarray, np.ndarray], float] | None, str]:
    """LPIPS (AlexNet) if its weights are on this machine, else ``(None, why not)``.

    Returns:
        A function ``(pred, gt) -> distance`` (lower is better), or None and the reason, which
        the report prints instead of a number.
    """
    try:
        import lpips  # optional: only where its weights can be found
        import torch
    except ImportError:
        return None, "the `lpips` package is not installed"
    backbone = Path(torch.hub.get_dir()) / "checkpoints" / _ALEXNET_FILE
    if not backbone.is_file():
        return None, f"AlexNet weights {_ALEXNET_FILE} are not in the torch hub cache"
    net = lpips.LPIPS(net="alex", verbose=False).eval()

    def distance(pred: np.ndarray, gt: np.ndarray) -> float:
        to_t = lambda x: torch.from_numpy(x).permute(2, 0, 1)[None].float() * 2 - 1  # noqa: E731
        with torch.no_grad():
            return float(net(to_t(pred), to_t(gt)))

    return distance, "AlexNet LPIPS"


def consensus_distance(theta, theta_mean) -> float:
    """``||Θ_i − Θ̄|| / ||Θ̄||`` for one agent; the run reports its mean over agents."""
    return float((theta - theta_mean).norm() / theta_mean.norm().clamp_min(1e-12))
