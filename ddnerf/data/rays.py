"""Camera rays of posed images, and uniform random ray batches for training.

# Shapes: H image height, W image width, N views, M = N H W rays, B batch size.

Blender / OpenGL convention: the camera looks down its -z axis, +x right, +y up, and
image row v grows downwards. The ray through the centre of pixel (u, v) is
``o = t_c2w``, ``d = R_c2w [(u + ½ − c_x) / f_x, −(v + ½ − c_y) / f_y, −1]``; ``d`` is not
normalised, so ``o + t d`` lies at z-depth t in front of the camera. Without explicit
intrinsics, f_x = f_y = focal and (c_x, c_y) = (W/2, H/2).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch
from torch import Tensor

from ddnerf.data.views import Views

Intrinsics = float | tuple[float, float, float, float]
"""A focal length in pixels (principal point at the centre), or (f_x, f_y, c_x, c_y)."""


def camera_rays(
    height: int, width: int, intrinsics: Intrinsics, c2w: Tensor
) -> tuple[Tensor, Tensor]:
    """Origins and directions of the rays through every pixel centre.

    Args:
        height: image height H.
        width: image width W.
        intrinsics: focal length f in pixels, or (f_x, f_y, c_x, c_y).
        c2w: [4, 4] or [3, 4] camera-to-world matrix.

    Returns:
        (origins, dirs), each [H, W, 3] in ``c2w``'s dtype and device; ``dirs`` has
        camera-frame z component −1 (see module doc).
    """
    if isinstance(intrinsics, (int, float)):
        fx = fy = float(intrinsics)
        cx, cy = 0.5 * width, 0.5 * height
    else:
        fx, fy, cx, cy = (float(x) for x in intrinsics)
    kw = {"dtype": c2w.dtype, "device": c2w.device}
    u = (torch.arange(width, **kw) + 0.5 - cx) / fx
    v = (torch.arange(height, **kw) + 0.5 - cy) / fy
    vv, uu = torch.meshgrid(v, u, indexing="ij")
    d_cam = torch.stack([uu, -vv, -torch.ones_like(uu)], dim=-1)
    dirs = d_cam @ c2w[:3, :3].T
    origins = c2w[:3, 3].expand(height, width, 3)
    return origins, dirs


def ndc_rays(
    origins: Tensor, dirs: Tensor, height: int, width: int, fx: float, fy: float, near: float = 1.0
) -> tuple[Tensor, Tensor]:
    """Map rays given in a forward-facing camera frame into normalised device coordinates.

    The scene frame must have the cameras looking roughly down −z (LLFF after recentring).
    Each origin is first moved along its ray to the plane z = −near; then, with
    a_x = −2 f_x / W, a_y = −2 f_y / H, the projective map sends a point (x, y, z) to
    (a_x x / z, a_y y / z, 1 + 2 near / z). A ray becomes the straight segment
    ``o' + t' d'``, t' ∈ [0, 1), from the near plane (z' = −1) to infinity (z' = 1):

        o' = (a_x o_x / o_z, a_y o_y / o_z, 1 + 2 near / o_z)
        d' = (a_x (d_x / d_z − o_x / o_z), a_y (d_y / d_z − o_y / o_z), −2 near / o_z)

    Args:
        origins, dirs: [..., 3] rays (dirs need not be unit length; d_z < 0).
        height, width: image size in pixels.
        fx, fy: focal lengths in pixels.
        near: depth of the near plane in scene units (LLFF after rescaling: 1).

    Returns:
        (origins', dirs') in NDC, same shapes.
    """
    t = -(near + origins[..., 2]) / dirs[..., 2]
    o = origins + t[..., None] * dirs
    ox, oy, oz = o.unbind(-1)
    dx, dy, dz = dirs.unbind(-1)
    ax, ay = -2.0 * fx / width, -2.0 * fy / height
    o_ndc = torch.stack([ax * ox / oz, ay * oy / oz, 1.0 + 2.0 * near / oz], dim=-1)
    d_ndc = torch.stack(
        [ax * (dx / dz - ox / oz), ay * (dy / dz - oy / oz), -2.0 * near / oz], dim=-1
    )
    return o_ndc, d_ndc


class Rays(NamedTuple):
    """Rays to render: o + t d for t in [near, far] and the field's view directions.

    ``viewdirs`` is ``dirs`` except for NDC views, where the field is still given the
    world-space direction of the ray.
    """

    origins: Tensor
    dirs: Tensor
    viewdirs: Tensor


def view_rays(views: Views, n: int) -> Rays:
    """The rays through every pixel of view n, each [H, W, 3] float32 (NDC if ``views.ndc``)."""
    c2w = torch.from_numpy(np.ascontiguousarray(views.poses[n], dtype=np.float32))
    camera = views.camera(n)
    origins, dirs = camera_rays(views.height, views.width, camera, c2w)
    if not views.ndc:
        return Rays(origins, dirs, dirs)
    o_ndc, d_ndc = ndc_rays(origins, dirs, views.height, views.width, camera[0], camera[1])
    return Rays(o_ndc, d_ndc, dirs)


class RayBatch(NamedTuple):
    """A training batch: rays and the colours seen along them, each [B, 3], and the view each
    ray is of, int64 [B] (its index in the batcher's views)."""

    origins: Tensor
    dirs: Tensor
    rgb: Tensor
    viewdirs: Tensor
    frame: Tensor | None = None


def view_rays_world(views: Views, n: int) -> Rays:
    """The rays through every pixel of view n in world space, whether or not the views sample
    in NDC (``view_rays`` of the same views without ``ndc``)."""
    c2w = torch.from_numpy(np.ascontiguousarray(views.poses[n], dtype=np.float32))
    origins, dirs = camera_rays(views.height, views.width, views.camera(n), c2w)
    return Rays(origins, dirs, dirs)


def views_rays(views: Views, world: bool = False) -> tuple[Rays, Tensor]:
    """All rays of all views, flattened in (view, row, column) order; with ``world``, in world
    space even for NDC views (to be moved, then mapped to NDC per batch: pose refinement).

    Returns:
        (rays with each part [M, 3], rgb float32 [M, 3]).
    """
    rays_of = view_rays_world if world else view_rays
    parts = [rays_of(views, n) for n in range(len(views))]
    origins, dirs = (torch.cat([r[k].reshape(-1, 3) for r in parts]) for k in (0, 1))
    ndc = views.ndc and not world
    viewdirs = torch.cat([r.viewdirs.reshape(-1, 3) for r in parts]) if ndc else dirs
    rays = Rays(origins, dirs, viewdirs)
    rgb = torch.from_numpy(np.ascontiguousarray(views.images, dtype=np.float32)).reshape(-1, 3)
    return rays, rgb


class RayBatcher:
    """Uniform random batches of rays over all pixels of a set of views.

    All rays are precomputed once (float32, 36 bytes per pixel; 48 for NDC views; in world
    space with ``world``, see ``views_rays``). Each batch draws B pixel indices uniformly with
    replacement from the given generator, so the sequence of batches is fixed by the
    generator's seed.

    Attributes:
        num_rays: M, the number of pixels of all views together.
    """

    def __init__(
        self,
        views: Views,
        batch_size: int,
        generator: torch.Generator,
        device: torch.device | str | None = None,
        world: bool = False,
    ) -> None:
        if batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size}")
        self.device = torch.device(device) if device is not None else generator.device
        if self.device != generator.device:
            raise ValueError(
                f"the batcher's generator is on {generator.device}, its rays on {self.device}"
            )
        rays, rgb = views_rays(views, world)
        self.pixels = views.height * views.width
        same = rays.viewdirs is rays.dirs
        o, d = rays.origins.to(self.device), rays.dirs.to(self.device)
        self.rays = Rays(o, d, d if same else rays.viewdirs.to(self.device))
        self.rgb = rgb.to(self.device)
        self.num_rays = int(self.rgb.shape[0])
        self.batch_size = int(batch_size)
        self.generator = generator

    def next(self) -> RayBatch:
        """The next batch of B rays."""
        idx = torch.randint(
            self.num_rays, (self.batch_size,), generator=self.generator, device=self.device
        )
        o, d = self.rays.origins[idx], self.rays.dirs[idx]
        same = self.rays.viewdirs is self.rays.dirs
        frame = idx // self.pixels
        return RayBatch(o, d, self.rgb[idx], d if same else self.rays.viewdirs[idx], frame)
