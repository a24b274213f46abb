"""Reader for LLFF forward-facing scenes (``poses_bounds.npy`` + ``images_N/``).

# Shapes: N images, H image height, W image width.

On disk::

    root/poses_bounds.npy   float [N, 17]: per image a 3x5 matrix, row-major, then (near, far)
    root/images_8/*.png     the images shrunk 8x (also images_4/, images/ ...), sorted by name

The 3x5 matrix is a camera-to-world 3x4 whose rotation columns are the camera's
(down, right, backwards) axes, followed by the column (H, W, f) of the full-resolution
images. Row i pairs with the i-th image file in sorted order.

What the reader does, in order:

1. Reorders the axes to (right, up, backwards): ``[x, y, z] = [c₁, −c₀, c₂]`` (``views``
   convention).
2. Scales the scene so that the nearest depth bound is 1 / 0.75: translations and bounds are
   multiplied by ``s = 1 / (0.75 min(bounds))``, which puts the NDC near plane (z = −1)
   safely in front of all geometry.
3. Recentres: the average camera (mean centre; z = normalised sum of backwards axes;
   x = y_sum × z normalised; y = z × x) becomes the identity, so cameras look down −z.
4. Holds out every ``hold_every``-th image (0, 8, 16, ... by default) as the test split.

With ``ndc`` the views sample in normalised device coordinates (near 0, far 1); without,
along world rays from ``0.9 min(bounds)`` to ``max(bounds)``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ddnerf.data.config import DatasetConfig, HoldOut, PoseNoise
from ddnerf.data.partition import hold_out
from ddnerf.data.readers.files import (
    area_downscale,
    finite_float32,
    read_npy,
    read_rgba,
    scene_folder,
)
from ddnerf.data.realistic import perturbed_training
from ddnerf.data.views import DatasetError, Views

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")
BOUND_MARGIN = 0.75
"""The nearest depth bound lands at 1 / BOUND_MARGIN after rescaling."""


def llff_to_views_axes(c2w: np.ndarray) -> np.ndarray:
    """[N, 3, 4] (down, right, backwards, t) columns -> (right, up, backwards, t)."""
    return np.concatenate([c2w[:, :, 1:2], -c2w[:, :, 0:1], c2w[:, :, 2:4]], axis=2)


def _normalize(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


def average_pose(c2w: np.ndarray) -> np.ndarray:
    """The 4x4 "average camera" of [N, 3, 4] poses (step 3 of the module doc)."""
    center = c2w[:, :, 3].mean(0)
    z = _normalize(c2w[:, :, 2].sum(0))
    x = _normalize(np.cross(c2w[:, :, 1].sum(0), z))
    y = np.cross(z, x)
    out = np.eye(4)
    out[:3, :4] = np.stack([x, y, z, center], axis=1)
    return out


def recenter(c2w: np.ndarray) -> np.ndarray:
    """[N, 3, 4] poses expressed in the frame of their average pose; returns [N, 4, 4]."""
    full = np.tile(np.eye(4), (len(c2w), 1, 1))
    full[:, :3, :4] = c2w
    return np.linalg.inv(average_pose(c2w)) @ full


def read_poses_bounds(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Parse and check ``poses_bounds.npy``.

    Returns:
        (c2w [N, 3, 4] in LLFF axes, hwf [N, 3] full-resolution (H, W, f), bounds [N, 2]).

    Raises:
        DatasetError: missing or unreadable file, values that are not real numbers, shape other
            than [N, 17], non-finite or non-positive values where they must be positive.
    """
    arr = read_npy(path, "poses")
    if arr.ndim != 2 or arr.shape[1] != 17 or arr.shape[0] < 1:
        raise DatasetError(
            f"{path}: has shape {list(arr.shape)}, expected [N, 17] (a 3x5 pose and 2 bounds "
            "per image)"
        )
    arr = arr.astype(np.float64)
    bad = np.flatnonzero(~np.isfinite(arr).all(axis=1))
    if bad.size:
        raise DatasetError(f"{path}: row {int(bad[0])} has non-finite values")
    raw = arr[:, :15].reshape(-1, 3, 5)
    hwf, bounds = raw[:, :, 4], arr[:, 15:17]
    if (hwf <= 0).any():
        raise DatasetError(f"{path}: the (H, W, focal) column must be positive")
    if (bounds <= 0).any() or (bounds[:, 1] < bounds[:, 0]).any():
        row = int(np.flatnonzero((bounds <= 0).any(1) | (bounds[:, 1] < bounds[:, 0]))[0])
        raise DatasetError(
            f"{path}: row {row} has depth bounds {bounds[row].tolist()}, need 0 < near <= far"
        )
    return raw[:, :, :4], hwf, bounds


def _folder_factor(name: str) -> int | None:
    """k of an ``images_{k}/`` folder name (``images`` is 1), None for any other name."""
    if name == "images":
        return 1
    k = name.removeprefix("images_")
    return int(k) if k.isascii() and k.isdigit() and k == str(int(k)) and int(k) >= 1 else None


def find_images(root: Path, downscale: int) -> tuple[Path, int]:
    """The image folder to read for ``downscale`` and the factor still to apply to it.

    ``images_{downscale}/`` if present; else the largest ``images_{k}/`` (``images/`` is k = 1)
    with k dividing ``downscale``, shrunk by ``downscale / k`` more.

    Raises:
        DatasetError: no usable folder; the message lists the folders there are.
    """
    there = sorted(p.name for p in root.glob("images*") if p.is_dir())
    factors = {k: name for name in there if (k := _folder_factor(name)) is not None}
    usable = [k for k in factors if downscale % k == 0]
    if usable:  # only the folders there are: a huge downscale costs nothing to look up
        k = max(usable)
        return root / factors[k], downscale // k
    raise DatasetError(
        f"{root}: no image folder for downscale {downscale} (need images_{downscale}/ or "
        f"images_k/ with k dividing {downscale}); found {there or 'none'}"
    )


def _image_files(folder: Path) -> list[Path]:
    return sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)


def load_llff(
    root: str | Path, downscale: int = 8, hold_every: int = 8, ndc: bool = True
) -> tuple[Views, Views]:
    """Load an LLFF scene as (train, test) views (steps in the module doc).

    Args:
        root: scene folder holding ``poses_bounds.npy`` and ``images_*/``.
        downscale: image shrink factor relative to full resolution; ``images_{downscale}/``
            is used as is when present (fern: 8 gives 504x378).
        hold_every: every such image (0, k, 2k, ...) goes to the test split (>= 2).
        ndc: sample in normalised device coordinates (forward-facing scenes).

    Raises:
        DatasetError: bad poses file (also: too few poses for a training view, poses that
            cannot be recentred, a focal length out of range), no image folder, an image count
            that differs from the poses, undecodable images or images of different sizes.
    """
    root = scene_folder(root, downscale)
    poses_path = root / "poses_bounds.npy"
    c2w, hwf, bounds = read_poses_bounds(poses_path)
    train, test = hold_out(len(c2w), hold_every)
    if train.size == 0:
        raise DatasetError(
            f"{poses_path}: {len(c2w)} pose(s) leave no training view with hold_every={hold_every}"
        )
    poses, bounds = checked_normalise_poses(c2w, bounds, poses_path)
    images, files = read_images(root, downscale, len(c2w), poses_path)
    height, width = images.shape[1:3]
    with np.errstate(over="ignore", under="ignore"):
        fx = hwf[0, 2] * width / hwf[0, 1]
        fy = hwf[0, 2] * height / hwf[0, 0]
    if not (finite_float32([fx, fy]) and np.float32(fx) > 0 and np.float32(fy) > 0):
        raise DatasetError(
            f"{poses_path}: (H, W, focal) = {hwf[0].tolist()} gives focal lengths ({fx:g}, "
            f"{fy:g}) for the {width}x{height} images"
        )
    near, far = (0.0, 1.0) if ndc else (0.9 * float(bounds.min()), float(bounds.max()))
    intrinsics = None
    if not np.isclose(fx, fy, rtol=1e-6):
        intrinsics = np.tile([fx, fy, 0.5 * width, 0.5 * height], (len(files), 1))
    views = Views(
        images=images,
        poses=poses,
        focal=float(fx),
        height=height,
        width=width,
        near=near,
        far=far,
        names=[p.stem for p in files],
        file_bytes=np.asarray([p.stat().st_size for p in files], dtype=np.int64),
        intrinsics=None if intrinsics is None else intrinsics.astype(np.float32),
        ndc=ndc,
    )
    return views.subset(train), views.subset(test)


def read_images(
    root: Path, downscale: int, count: int, poses_path: Path
) -> tuple[np.ndarray, list[Path]]:
    """The scene's images as float32 [N, H, W, 3] at ``downscale``, and their files.

    Raises:
        DatasetError: no image folder, a count other than the ``count`` poses, an undecodable
            image, or images of different sizes.
    """
    folder, extra = find_images(root, downscale)
    files = _image_files(folder)
    if len(files) != count:
        raise DatasetError(
            f"{folder}: holds {len(files)} images but {poses_path} has {count} poses"
        )
    images: list[np.ndarray] = []
    for path in files:
        rgba = read_rgba(path)
        h, w = rgba.shape[:2]
        if extra > min(h, w):
            raise DatasetError(
                f"{path}: downscale {downscale} exceeds the image size: it shrinks the {h}x{w} "
                f"(H x W) images of {folder.name}/ {extra}x more, leaving no pixel; use at most "
                f"{downscale // extra * min(h, w)}"
            )
        rgb = area_downscale(rgba[..., :3], extra)
        if images and rgb.shape != images[0].shape:
            raise DatasetError(
                f"{path}: image size {rgb.shape[:2]} differs from {images[0].shape[:2]}"
            )
        images.append(rgb)
    return np.stack(images).astype(np.float32), files


def checked_normalise_poses(
    c2w: np.ndarray, bounds: np.ndarray, path: Path
) -> tuple[np.ndarray, np.ndarray]:
    """``normalise_poses``, or DatasetError naming ``path`` when the result is not finite.

    That happens for degenerate rotations (the average camera has no axes: zero or parallel
    columns) and for extreme values (translations or bounds that overflow when scaled).
    """
    with np.errstate(all="ignore"):
        try:
            poses, scaled = normalise_poses(c2w, bounds)
            finite = finite_float32(poses) and finite_float32(scaled)
        except np.linalg.LinAlgError:  # the average camera is singular
            finite = False
    if not finite:
        raise DatasetError(
            f"{path}: the poses cannot be scaled and recentred (degenerate rotations, or "
            "translations or bounds too large or small)"
        )
    return poses, scaled


def normalise_poses(c2w: np.ndarray, bounds: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Steps 1-3 of the module doc: [N, 3, 4] LLFF poses -> float32 [N, 4, 4], scaled bounds."""
    scale = 1.0 / (BOUND_MARGIN * bounds.min())
    c2w = llff_to_views_axes(c2w)
    c2w[:, :, 3] *= scale
    return recenter(c2w).astype(np.float32), bounds * scale


@dataclass
class LLFFConfig(DatasetConfig, HoldOut, PoseNoise):
    """A forward-facing LLFF scene (``dataset=llff``); its ray bounds come from
    ``poses_bounds.npy`` (or NDC's 0 and 1), and "downscale" is relative to full resolution and
    picks ``images_{downscale}/``. ``PoseNoise`` perturbs its training cameras, moving them by a
    fraction of the nearest depth bound (``1 / BOUND_MARGIN`` after rescaling).

    Attributes:
        ndc: sample rays in normalised device coordinates (forward-facing scenes).
    """

    name: str = "llff"
    ndc: bool = True


def read(cfg: LLFFConfig, cache_dir: Path) -> tuple[Views, Views]:
    """(train, test) of the scene at ``cfg.root``: every ``hold_every``-th image is a test view."""
    train, test = load_llff(cfg.root, cfg.downscale, cfg.hold_every, cfg.ndc)
    return perturbed_training(train, cfg, scale=1.0 / BOUND_MARGIN), test
