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

import json
import math
from pathlib import Path

import cv2
import numpy as np

from ddnerf.data.views import DatasetError, Views


def composite(rgba: np.ndarray, white_background: bool) -> np.ndarray:
    """Composite straight (non-premultiplied) RGBA over a constant background.

    ``rgb_out = rgb * a + b (1 - a)`` with ``b = 1`` on white, ``b = 0`` on black.

    Args:
        rgba: float [..., 4] in [0, 1].
        white_background: background colour 1 (white) or 0 (black).

    Returns:
        float32 [..., 3].
    """
    rgb, alpha = rgba[..., :3], rgba[..., 3:4]
    out = rgb * alpha
    if white_background:
        out = out + (1.0 - alpha)
    return out.astype(np.float32)


def area_downscale(image: np.ndarray, factor: int) -> np.ndarray:
    """Resize by ``1 / factor`` with ``cv2.INTER_AREA`` to ``(H // factor, W // factor)``.

    When ``factor`` divides the size this is the mean over each ``factor x factor`` block.
    Otherwise the size is floored and the whole image is area-resampled into it, which
    keeps the field of view but makes pixels very slightly non-square.
    """
    if factor == 1:
        return image
    h, w = image.shape[:2]
    return cv2.resize(image, (w // factor, h // factor), interpolation=cv2.INTER_AREA)


def downscale_depth(depth: np.ndarray, factor: int) -> np.ndarray:
    """Downscale a z-depth map, ignoring background: ``z = Σ_hit z_p / #hit`` per block.

    A block with no hit pixel stays 0 (background). Plain area averaging would mix the
    background zeros into silhouette depths; this mean over hit pixels does not.
    """
    if factor == 1:
        return depth
    hit = (depth > 0).astype(np.float32)
    num = area_downscale(depth.astype(np.float32) * hit, factor)
    den = area_downscale(hit, factor)
    return np.where(den > 0, num / np.maximum(den, 1e-12), 0.0).astype(np.float32)


def read_rgba(path: Path) -> np.ndarray:
    """Read an image file as float32 RGBA [H, W, 4] in [0, 1]; alpha 1 when absent.

    Raises:
        DatasetError: the file is missing or does not decode.
    """
    if not path.is_file():
        raise DatasetError(f"{path}: image file does not exist")
    raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if raw is None:
        raise DatasetError(f"{path}: image could not be decoded (truncated or not an image)")
    scale = float(np.iinfo(raw.dtype).max) if np.issubdtype(raw.dtype, np.integer) else 1.0
    img = raw.astype(np.float32) / scale
    if img.ndim == 2:
        img = img[..., None]
    channels = img.shape[2]
    if channels == 1:
        img = np.concatenate([img, img, img, np.ones_like(img)], axis=-1)
    elif channels == 3:
        img = np.concatenate([img[..., ::-1], np.ones_like(img[..., :1])], axis=-1)
    elif channels == 4:
        img = img[..., [2, 1, 0, 3]]
    else:
        raise DatasetError(f"{path}: image has {channels} channels, expected 1, 3 or 4")
    return np.ascontiguousarray(img)


def read_json(path: Path, what: str) -> dict:
    """A JSON file whose top level is an object (every reader's camera files).

    Raises:
        DatasetError: the file is missing, is not JSON, or its top level is not an object;
            ``what`` names the file's role ("transforms", "cameras", ...).
    """
    if not path.is_file():
        raise DatasetError(f"{path}: {what} file does not exist")
    try:
        meta = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise DatasetError(f"{path}: invalid JSON ({err})") from err
    if not isinstance(meta, dict):
        raise DatasetError(f"{path}: top level must be a JSON object")
    return meta


def scene_folder(root: str | Path, downscale: int) -> Path:
    """``root`` as a Path, checked to be a folder, with ``downscale`` an integer >= 1.

    Raises:
        DatasetError: the folder is missing or the downscale is not an integer >= 1.
    """
    root = Path(root)
    if not root.is_dir():
        raise DatasetError(f"{root}: dataset folder does not exist")
    if int(downscale) != downscale or downscale < 1:
        raise DatasetError(f"{root}: downscale must be an integer >= 1, got {downscale}")
    return root


def read_npy(path: Path, what: str) -> np.ndarray:
    """A ``.npy`` array read without pickles.

    Raises:
        DatasetError: the file is missing or is not a readable ``.npy`` array; ``what`` names
            the file's role ("depth", "poses").
    """
    if not path.is_file():
        raise DatasetError(f"{path}: {what} file does not exist")
    try:
        return np.load(path, allow_pickle=False)
    except (ValueError, OSError) as err:
        raise DatasetError(f"{path}: {what} file could not be read ({err})") from err


def _read_transforms(path: Path) -> tuple[float, list[dict]]:
    """Parse and check ``transforms_{split}.json``; returns (camera_angle_x, frames)."""
    meta = read_json(path, "transforms")
    for key in ("camera_angle_x", "frames"):
        if key not in meta:
            raise DatasetError(f"{path}: missing key '{key}'")
    frames = meta["frames"]
    if not isinstance(frames, list) or not frames:
        raise DatasetError(f"{path}: 'frames' must be a non-empty list")
    for i, frame in enumerate(frames):
        for key in ("file_path", "transform_matrix"):
            if not isinstance(frame, dict) or key not in frame:
                raise DatasetError(f"{path}: frame {i} is missing key '{key}'")
        if np.asarray(frame["transform_matrix"]).shape != (4, 4):
            raise DatasetError(f"{path}: frame {i} 'transform_matrix' is not 4x4")
    with_depth = ["depth_file_path" in f for f in frames]
    if any(with_depth) and not all(with_depth):
        i = with_depth.index(False)
        raise DatasetError(f"{path}: frame {i} lacks 'depth_file_path' while others have it")
    return float(meta["camera_angle_x"]), frames


def _resolve(root: Path, file_path: str, default_suffix: str) -> Path:
    """Path of a frame file relative to ``root``, adding ``default_suffix`` if it has none."""
    path = root / file_path
    return path if path.suffix else path.with_name(path.name + default_suffix)


def _read_depth(path: Path, shape: tuple[int, int]) -> np.ndarray:
    """Read a float32 [H, W] ``.npy`` z-depth map and check its shape."""
    depth = read_npy(path, "depth")
    if depth.shape != shape:
        raise DatasetError(f"{path}: depth has shape {depth.shape}, image is {shape}")
    return depth.astype(np.float32)


def _read_frames(
    root: Path, frames: list[dict], downscale: int, white_background: bool
) -> tuple[list[np.ndarray], list[np.ndarray], list[str], list[int]]:
    """Read, composite and downscale every frame; returns (images, depths, names, file sizes)."""
    images, depths, names, sizes = [], [], [], []
    full_shape = None
    for frame in frames:
        path = _resolve(root, frame["file_path"], ".png")
        rgba = read_rgba(path)
        if full_shape is None:
            full_shape = rgba.shape[:2]
            if min(full_shape) < downscale:
                raise DatasetError(f"{path}: downscale {downscale} exceeds image size {full_shape}")
        elif rgba.shape[:2] != full_shape:
            raise DatasetError(f"{path}: image size {rgba.shape[:2]} differs from {full_shape}")
        images.append(area_downscale(composite(rgba, white_background), downscale))
        sizes.append(path.stat().st_size)
        if "depth_file_path" in frame:
            depth_path = root / frame["depth_file_path"]
            depth = _read_depth(depth_path, full_shape)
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
        DatasetError: missing folder or file, bad JSON, undecodable image, image sizes
            that differ within the split, or a downscale larger than the image.
    """
    root = scene_folder(root, downscale)
    downscale = int(downscale)
    transforms = root / f"transforms_{split}.json"
    angle, frames = _read_transforms(transforms)
    images, depths, names, sizes = _read_frames(root, frames, downscale, white_background)
    height, width = images[0].shape[:2]
    poses = np.stack([np.asarray(f["transform_matrix"], dtype=np.float32) for f in frames])
    return Views(
        images=np.stack(images).astype(np.float32),
        poses=poses,
        focal=0.5 * width / math.tan(0.5 * angle),
        height=height,
        width=width,
        near=float(near),
        far=float(far),
        names=names,
        depths=np.stack(depths) if depths else None,
        file_bytes=np.asarray(sizes, dtype=np.int64),
    )
