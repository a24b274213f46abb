"""Reader for the Blender / NeRF-synthetic layout.

# Shapes: N frames, H image height, W image width, d downscale factor.

On disk::

    root/transforms_{split}.json   {"camera_angle_x": float, "frames": [
                                      {"file_path": "./train/r_0", "transform_matrix": 4x4,
                                       "depth_file_path": "./train/r_0_depth.npy"  (optional)}]}
    root/train/r_0.png             RGBA or RGB, 8 or 16 bit

``file_path`` usually has no extension; ``.png`` is appended then. ``depth_file_path``
is an extension of the format (written by ``procedural.generate_procedural``): a float32
``.npy`` z-depth map at full resolution, 0 = background (see ``views``).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ddnerf.data.config import DatasetConfig, NearFar, PoseNoise
from ddnerf.data.readers.files import (
    area_downscale,
    by_note,
    check_downscale,
    check_frames,
    composite,
    downscale_depth,
    finite_float32,
    focal_from_angle,
    read_json,
    read_npy,
    read_number,
    read_rgba,
    scene_folder,
)
from ddnerf.data.realistic import perturbed_training
from ddnerf.data.views import DatasetError, Views


def _read_transforms(path: Path) -> tuple[float, list[dict]]:
    """Parse and check ``transforms_{split}.json``; returns (camera_angle_x, frames)."""
    meta = read_json(path, "transforms")
    for key in ("camera_angle_x", "frames"):
        if key not in meta:
            raise DatasetError(f"{path}: missing key '{key}'")
    angle = read_number(meta["camera_angle_x"], f"{path}: 'camera_angle_x'")
    frames = check_frames(meta, path)
    with_depth = ["depth_file_path" in f for f in frames]
    if any(with_depth) and not all(with_depth):
        i = with_depth.index(False)
        raise DatasetError(f"{path}: frame {i} lacks 'depth_file_path' while others have it")
    return angle, frames


def _resolve(root: Path, file_path: str, default_suffix: str) -> Path:
    """Path of a frame file relative to ``root``, adding ``default_suffix`` if it has none."""
    path = root / file_path
    return path if path.suffix else path.parent / (path.name + default_suffix)


def _read_depth(path: Path, shape: tuple[int, int], named_by: str) -> np.ndarray:
    """Read a float32 [H, W] ``.npy`` z-depth map and check its shape and values."""
    depth = read_npy(path, "depth", named_by)
    if depth.shape != shape:
        raise DatasetError(
            f"{path}: depth has shape {depth.shape}, image is {shape}{by_note(named_by)}"
        )
    if not finite_float32(depth) or (depth < 0).any():
        raise DatasetError(
            f"{path}: depth must be finite and >= 0 (0: background){by_note(named_by)}"
        )
    return depth.astype(np.float32)


def _read_frames(
    root: Path, transforms: Path, frames: list[dict], downscale: int, white_background: bool
) -> tuple[list[np.ndarray], list[np.ndarray], list[str], list[int]]:
    """Read, composite and downscale every frame; returns (images, depths, names, file sizes)."""
    images, depths, names, sizes = [], [], [], []
    full_shape = None
    for i, frame in enumerate(frames):
        path = _resolve(root, frame["file_path"], ".png")
        named_by = f"frame {i} of {transforms.name}"
        rgba = read_rgba(path, named_by)
        if full_shape is None:
            full_shape = rgba.shape[:2]
            check_downscale(path, full_shape, downscale)
        elif rgba.shape[:2] != full_shape:
            raise DatasetError(f"{path}: image size {rgba.shape[:2]} differs from {full_shape}")
        images.append(area_downscale(composite(rgba, white_background), downscale))
        sizes.append(path.stat().st_size)
        if "depth_file_path" in frame:
            depth_path = root / frame["depth_file_path"]
            depth = _read_depth(depth_path, full_shape, named_by)
            depths.append(downscale_depth(depth, downscale))
            sizes[-1] += depth_path.stat().st_size
        names.append(path.stem)
    return images, depths, names, sizes


def load_blender(
    root: str | Path,
    split: str,
    downscale: int = 1,
    white_background: bool = True,
    near: float = 2.0,
    far: float = 6.0,
) -> Views:
    """Load one split of a Blender-layout scene.

    Images are area-averaged at full resolution after compositing, i.e. the result is
    the mean of the composited pixels of each block (equivalently, premultiplied RGB and
    alpha are averaged). Focal: ``f = 0.5 W / tan(0.5 camera_angle_x)`` with W the loaded
    width. Sizes not divisible by ``downscale`` are floored (see ``area_downscale``).
    Depth maps, when present, are reduced with ``downscale_depth``.

    Args:
        root: scene folder holding ``transforms_{split}.json``.
        split: "train", "val" or "test" (any name with a transforms file).
        downscale: integer factor >= 1 by which images are shrunk.
        white_background: composite RGBA on white (True) or black (False).
        near: near bound stored in the returned views.
        far: far bound stored in the returned views.

    Raises:
        DatasetError: missing folder or file, bad JSON, a malformed frame (paths, matrix),
            ``camera_angle_x`` not in (0, π), undecodable image, image sizes that differ
            within the split, a depth map of another size or with negative or non-finite
            values, or a downscale larger than the image.
    """
    root = scene_folder(root, downscale)
    downscale = int(downscale)
    transforms = root / f"transforms_{split}.json"
    angle, frames = _read_transforms(transforms)
    images, depths, names, sizes = _read_frames(
        root, transforms, frames, downscale, white_background
    )
    height, width = images[0].shape[:2]
    poses = np.stack([np.asarray(f["transform_matrix"], dtype=np.float32) for f in frames])
    return Views(
        images=np.stack(images).astype(np.float32),
        poses=poses,
        focal=focal_from_angle(angle, width, f"{transforms}: 'camera_angle_x'"),
        height=height,
        width=width,
        near=float(near),
        far=float(far),
        names=names,
        depths=np.stack(depths) if depths else None,
        file_bytes=np.asarray(sizes, dtype=np.int64),
    )


@dataclass
class BlenderConfig(DatasetConfig, NearFar, PoseNoise):
    """A NeRF-synthetic (Blender) scene at ``root`` (``dataset=blender``); ``PoseNoise`` perturbs
    its training cameras."""

    name: str = "blender"


def splits(folder: Path, cfg: DatasetConfig) -> tuple[Views, Views]:
    """(train, test) splits of the Blender-layout scene in ``folder``, as ``cfg`` (a schema with
    ``NearFar`` and ``PoseNoise``) asks: the training cameras perturbed by a fraction of their
    distance to the origin, the scene's centre (``realistic.perturbed_training``)."""
    kw = {"downscale": cfg.downscale, "white_background": cfg.white_background}
    kw.update(near=cfg.near, far=cfg.far)
    train = perturbed_training(load_blender(folder, "train", **kw), cfg)
    return train, load_blender(folder, "test", **kw)


def read(cfg: BlenderConfig, cache_dir: Path) -> tuple[Views, Views]:
    """(train split, whole test split) of the scene at ``cfg.root``."""
    return splits(Path(cfg.root), cfg)
