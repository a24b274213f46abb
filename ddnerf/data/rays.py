"""Camera rays of posed images, and uniform random ray batches for training.

# Shapes: H image height, W image width, N views, M = N H W rays, B batch size.

Blender / OpenGL convention: the camera looks down its -z axis, +x right, +y up, and
image row v grows downwards. The ray through the centre of pixel (u, v) is
``o = t_c2w``, ``d = R_c2w [(u + ½ − W/2) / f, −(v + ½ − H/2) / f, −1]``; ``d`` is not
normalised, so ``o + t d`` lies at z-depth t in front of the camera.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

from ddnerf.data.views import Views


def camera_rays(height: int, width: int, focal: float, c2w: Tensor) -> tuple[Tensor, Tensor]:
    """Origins and directions of the rays through every pixel centre.

    Args:
        height: image height H.
        width: image width W.
        focal: focal length f in pixels.
        c2w: [4, 4] or [3, 4] camera-to-world matrix.

    Returns:
        (origins, dirs), each [H, W, 3] in ``c2w``'s dtype and device; ``dirs`` has
        camera-frame z component −1 (see module doc).
    """
    kw = {"dtype": c2w.dtype, "device": c2w.device}
    u = (torch.arange(width, **kw) + 0.5 - 0.5 * width) / focal
    v = (torch.arange(height, **kw) + 0.5 - 0.5 * height) / focal
    vv, uu = torch.meshgrid(v, u, indexing="ij")
    d_cam = torch.stack([uu, -vv, -torch.ones_like(uu)], dim=-1)
    dirs = d_cam @ c2w[:3, :3].T
    origins = c2w[:3, 3].expand(height, width, 3)
    return origins, dirs


def views_rays(views: Views) -> tuple[Tensor, Tensor, Tensor]:
    """All rays of all views, flattened in (view, row, column) order.

    Returns:
        (origins, dirs, rgb), each float32 [M, 3].
    """
    poses = torch.from_numpy(np.ascontiguousarray(views.poses, dtype=np.float32))
    origins, dirs = [], []
    for c2w in poses:
        o, d = camera_rays(views.height, views.width, views.focal, c2w)
        origins.append(o.reshape(-1, 3))
        dirs.append(d.reshape(-1, 3))
    rgb = torch.from_numpy(np.ascontiguousarray(views.images, dtype=np.float32)).reshape(-1, 3)
    return torch.cat(origins), torch.cat(dirs), rgb


class RayBatcher:
    """Uniform random batches of rays over all pixels of a set of views.

    All rays are precomputed once (float32, 36 bytes per pixel). Each batch draws B
    pixel indices uniformly with replacement from the given generator, so the sequence
    of batches is fixed by the generator's seed.

    Attributes:
        num_rays: M, the number of pixels of all views together.
    """

    def __init__(self, views: Views, batch_size: int, generator: torch.Generator) -> None:
        if batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size}")
        self.origins, self.dirs, self.rgb = views_rays(views)
        self.num_rays = int(self.rgb.shape[0])
        self.batch_size = int(batch_size)
        self.generator = generator

    def next(self) -> tuple[Tensor, Tensor, Tensor]:
        """The next batch: (origins, dirs, rgb), each float32 [B, 3]."""
        idx = torch.randint(self.num_rays, (self.batch_size,), generator=self.generator)
        return self.origins[idx], self.dirs[idx], self.rgb[idx]
