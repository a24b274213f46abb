"""The scene box from the cameras: where a field with a box (the hash grid) puts its cells.

# Shapes: N views, P points.

The rule (``scene_box``), from the training cameras' poses, intrinsics and near/far only:

1. NDC views (forward-facing LLFF): the smallest cube holding every camera's border rays in
   NDC, from the near plane (t = 0) to infinity (t = 1): [−1, 1]³ for the camera NDC is
   defined by, wider for the cameras beside it (fern: a half-side of 1.43).
2. Cameras that look at one place (an object captured from around it): the focus is the point
   nearest every optical axis in the least-squares sense; it must lie in front of at least
   ``FRONT_SHARE`` of the cameras, between their near and far, and the axes must not be
   close to parallel (the smallest eigenvalue of Σ (I − d dᵀ) / N at least ``MIN_SPREAD``).
   The box is the cube around the focus whose half-side is ``margin`` times the median,
   over the cameras, of ``r = |c − focus| sin(θ)``, θ the camera's narrower half field of
   view: the largest sphere around the focus that fills the camera's view. On lego (cameras
   at radius 4.03, θ = 0.346 rad) that is a half-side of 1.50 around (0, 0, 0), the box that
   NeRF-synthetic scenes are usually given by hand.
3. Any other cameras (looking outward, along a corridor, forward without NDC): the smallest
   cube around every point the cameras can sample, the corners and centre of each image at
   the near and the far distance.

Beyond the box (``reaches_beyond``): when the far distance takes the cameras' rays past
``REACH`` half-sides from the box's centre (in the L∞ norm), the scene has content the box
cannot hold (a real capture's background), and the fast field contracts space beyond the box
into a shell around it. On lego the far corners reach 2.4 half-sides (near 2, far 6), on a
phone capture with near 0.1 and far 10 around an object a metre away, tens. NDC views never
contract: their box already holds everything.

All agents compute the same box: each reads the same training cameras (poses, not images).
"""

from __future__ import annotations

import numpy as np

from ddnerf.data.rays import view_rays
from ddnerf.data.views import Views

FRONT_SHARE = 0.9
MIN_SPREAD = 0.05
MARGIN = 1.1
REACH = 3.0


def optical_axes(views: Views) -> tuple[np.ndarray, np.ndarray]:
    """Camera centres [N, 3] and unit viewing directions [N, 3] (each camera's −z axis)."""
    poses = views.poses.astype(np.float64)
    return poses[:, :3, 3], -poses[:, :3, 2] / np.linalg.norm(poses[:, :3, 2], axis=1)[:, None]


def focus_point(centers: np.ndarray, dirs: np.ndarray) -> tuple[np.ndarray, float]:
    """The point nearest every line ``c + t d`` (least squares), and the spread of the
    directions: the smallest eigenvalue of Σ (I − d dᵀ) / N (0 when all are parallel, 2/3 when
    they point every way)."""
    projectors = np.eye(3)[None] - dirs[:, :, None] * dirs[:, None, :]
    a = projectors.sum(0)
    b = np.einsum("nij,nj->i", projectors, centers)
    spread = float(np.linalg.eigvalsh(a / len(dirs))[0])
    if spread < 1e-9:
        return centers.mean(0), spread
    return np.linalg.solve(a, b), spread


def half_fov(views: Views) -> np.ndarray:
    """Each camera's narrower half field of view θ [N], radians."""
    k = np.array([views.camera(n) for n in range(len(views))], dtype=np.float64)
    fx, fy, cx, cy = k.T
    half_w = np.maximum(cx, views.width - cx) / fx
    half_h = np.maximum(cy, views.height - cy) / fy
    return np.arctan(np.minimum(half_w, half_h))


def frustum_points(views: Views) -> np.ndarray:
    """The corners and centre of every image at the near and the far distance, [10 N, 3]."""
    points = []
    for n in range(len(views)):
        fx, fy, cx, cy = views.camera(n)
        u = np.array([0.0, views.width, 0.0, views.width, cx])
        v = np.array([0.0, 0.0, views.height, views.height, cy])
        cam = np.stack([(u - cx) / fx, -(v - cy) / fy, -np.ones_like(u)], axis=1)
        rot, centre = views.poses[n, :3, :3].astype(np.float64), views.poses[n, :3, 3]
        dirs = cam @ rot.T
        for t in (views.near, views.far):
            points.append(centre + t * dirs)
    return np.concatenate(points)


def ndc_border_points(views: Views) -> np.ndarray:
    """The NDC points of every view's border rays at t = 0 (the near plane) and t = 1
    (infinity), [P, 3]: the projective map keeps lines straight, so the NDC frustums' extremes
    lie on them."""
    points = []
    for n in range(len(views)):
        rays = view_rays(views, n)
        o, d = rays.origins.numpy(), rays.dirs.numpy()
        o = np.concatenate([o[[0, -1]].reshape(-1, 3), o[:, [0, -1]].reshape(-1, 3)])
        d = np.concatenate([d[[0, -1]].reshape(-1, 3), d[:, [0, -1]].reshape(-1, 3)])
        points += [o, o + d]
    return np.concatenate(points).astype(np.float64)


def cube_around(points: np.ndarray) -> tuple[np.ndarray, float]:
    """Centre [3] and half-side of the smallest axis-aligned cube holding points [P, 3]."""
    lo, hi = points.min(0), points.max(0)
    return 0.5 * (lo + hi), 0.5 * float((hi - lo).max())


def scene_box(views: Views, margin: float = MARGIN) -> tuple[np.ndarray, str]:
    """The box [2, 3] (min corner, max corner; a cube) for the field, and which rule chose it
    ("ndc", "focus" or "frustum"; see the module doc).

    Raises:
        ValueError: no views, or cameras that give no finite box.
    """
    if not len(views):
        raise ValueError("no training views: cannot derive the scene box from the cameras")
    if views.ndc:
        center, half, rule = *cube_around(ndc_border_points(views)), "ndc"
        return np.stack([center - half, center + half]).astype(np.float32), rule
    centers, dirs = optical_axes(views)
    focus, spread = focus_point(centers, dirs)
    depth = np.einsum("ni,ni->n", focus[None] - centers, dirs)
    in_front = (depth >= views.near) & (depth <= views.far)
    if spread >= MIN_SPREAD and in_front.mean() >= FRONT_SHARE:
        distance = np.linalg.norm(centers - focus[None], axis=1)
        half = margin * float(np.median(distance * np.sin(half_fov(views))))
        center, rule = focus, "focus"
    else:
        center, half, rule = *cube_around(frustum_points(views)), "frustum"
    box = np.stack([center - half, center + half]).astype(np.float32)
    if not (np.isfinite(box).all() and half > 0):
        raise ValueError(f"the training cameras give no finite scene box ({rule} rule: {box})")
    return box, rule


def reaches_beyond(views: Views, box: np.ndarray, reach: float = REACH) -> bool:
    """Whether the cameras' far planes reach more than ``reach`` half-sides of ``box`` [2, 3]
    from its centre (L∞): space beyond the box then holds part of the scene."""
    if views.ndc or not len(views):
        return False
    centre, half = 0.5 * (box[0] + box[1]), 0.5 * float((box[1] - box[0]).max())
    points = frustum_points(views)
    return bool(np.abs((points - centre) / half).max() > reach)
