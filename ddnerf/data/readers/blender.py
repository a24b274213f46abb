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

FLOAT32_MAX = float(np.finfo(np.float32).max)
"""Views hold float32: a pose or camera value beyond this would be stored as infinity."""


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


def check_downscale(path: Path, shape: tuple[int, ...], factor: int) -> None:
    """Raise DatasetError naming ``path`` unless shrinking an image of ``shape`` (H, W, ...) by
    ``factor`` leaves at least one pixel on each side (``factor <= min(H, W)``)."""
    h, w = shape[:2]
    if factor > min(h, w):
        raise DatasetError(
            f"{path}: downscale {factor} exceeds the image size {h}x{w} (H x W): it "
            f"would leave no pixel; use at most {min(h, w)}"
        )


def area_downscale(image: np.ndarray, factor: int) -> np.ndarray:
    """Resize by ``1 / factor`` with ``cv2.INTER_AREA`` to ``(H // factor, W // factor)``.

    When ``factor`` divides the size this is the mean over each ``factor x factor`` block.
    Otherwise the size is floored and the whole image is area-resampled into it, which
    keeps the field of view but makes pixels very slightly non-square.

    Raises:
        ValueError: ``factor`` is not in 1..min(H, W) (readers check first, naming the file:
            ``check_downscale``).
    """
    h, w = image.shape[:2]
    if not 1 <= factor <= min(h, w):
        raise ValueError(f"downscale {factor} must be in 1..{min(h, w)} for a {h}x{w} image")
    if factor == 1:
        return image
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


def require_file(path: Path, what: str, named_by: str | None = None) -> None:
    """Raise DatasetError unless ``path`` is a file.

    Args:
        what: the file's role in the message ("image", "depth", "transforms", ...).
        named_by: the metadata entry that names the file, e.g. "frame 2 of transforms.json".
    """
    if not path.is_file():
        raise DatasetError(f"{path}: {what} file does not exist{_by(named_by)}")


def _by(named_by: str | None) -> str:
    """The " (named by ...)" end of a message about a file, or nothing."""
    return f" (named by {named_by})" if named_by else ""


def read_rgba(path: Path, named_by: str | None = None) -> np.ndarray:
    """Read an image file as float32 RGBA [H, W, 4] in [0, 1]; alpha 1 when absent.

    Raises:
        DatasetError: the file is missing (see ``require_file`` for ``named_by``) or does not
            decode.
    """
    require_file(path, "image", named_by)
    raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if raw is None:
        raise DatasetError(
            f"{path}: image could not be decoded (truncated or not an image){_by(named_by)}"
        )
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
    require_file(path, what)
    try:
        meta = json.loads(path.read_text())
    except (ValueError, RecursionError) as err:  # also bad UTF-8 and over-long integers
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


def read_npy(path: Path, what: str, named_by: str | None = None) -> np.ndarray:
    """A ``.npy`` array of real numbers (bool, integer or float), read without pickles.

    Raises:
        DatasetError: the file is missing (see ``require_file`` for ``what`` and ``named_by``),
            is not a readable ``.npy`` array, or holds something other than real numbers.
    """
    require_file(path, what, named_by)
    try:
        arr = np.load(path, allow_pickle=False)
    except Exception as err:
        # np.load parses the header with ast.literal_eval, so a damaged file raises whatever
        # that raises (SyntaxError, tokenize.TokenError, ...), besides ValueError and EOFError
        raise DatasetError(f"{path}: {what} file could not be read ({err}){_by(named_by)}") from err
    if not isinstance(arr, np.ndarray):  # an .npz archive
        raise DatasetError(f"{path}: {what} file is not a single .npy array{_by(named_by)}")
    if arr.dtype.kind not in "biuf":
        raise DatasetError(
            f"{path}: {what} file holds {arr.dtype} values, not real numbers{_by(named_by)}"
        )
    return arr


def _shown(value: object, limit: int = 40) -> str:
    """``repr(value)``, cut to ``limit`` characters (values come from arbitrary JSON)."""
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def read_number(value: object, what: str) -> float:
    """A JSON value that must be a finite number (not a bool), as a float.

    Raises:
        DatasetError: starting with ``what`` (e.g. "path: frame 2 'fl_x'"), for any other value.
    """
    number = isinstance(value, (int, float)) and not isinstance(value, bool)
    try:
        finite = number and math.isfinite(value)
    except OverflowError:  # an integer beyond float range
        finite = False
    if not finite:
        raise DatasetError(f"{what} must be a finite number, got {_shown(value)}")
    return float(value)


def focal_from_angle(angle: float, size: float, what: str) -> float:
    """``f = ½ size / tan(½ angle)``: the focal length of a field of view ``angle`` in radians.

    Raises:
        DatasetError: starting with ``what``, unless 0 < angle < π and f is a positive float32.
    """
    if not 0.0 < angle < math.pi:
        raise DatasetError(f"{what} = {angle} is not in (0, π) radians")
    tan = math.tan(0.5 * angle)
    focal = 0.5 * size / tan if tan > 0.0 else math.inf
    if not 0.0 < focal <= FLOAT32_MAX:
        raise DatasetError(f"{what} = {angle} gives the focal length {focal:g} pixels")
    return focal


def finite_float32(values: object) -> bool:
    """Whether every value is finite once stored as float32 (|x| <= ``FLOAT32_MAX``)."""
    with np.errstate(invalid="ignore"):
        v = np.asarray(values, dtype=np.float64)
        return bool((np.abs(v) <= FLOAT32_MAX).all())  # false for nan and inf too


def as_matrix(value: object, shape: tuple[int, int], path: Path, what: str) -> np.ndarray:
    """``value`` (parsed JSON) as a float64 matrix of ``shape``, finite in float32.

    Raises:
        DatasetError: naming ``path`` and ``what`` (e.g. "frame 2 'transform_matrix'"), for
            another shape, entries that are not numbers, or entries beyond float32.
    """
    try:
        m = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError, OverflowError):  # not numbers, ragged, or ints beyond float
        m = None
    if m is None or m.shape != shape:
        raise DatasetError(f"{path}: {what} is not a {shape[0]}x{shape[1]} matrix of numbers")
    if not finite_float32(m):
        raise DatasetError(f"{path}: {what} has non-finite values (or beyond float32)")
    return m


def non_empty_string(frame: dict, key: str, path: Path, what: str) -> str:
    """``frame[key]``, checked to be a non-empty string; ``what`` names the entry in messages."""
    value = frame[key]
    if not isinstance(value, str) or not value:
        raise DatasetError(
            f"{path}: {what} '{key}' must be a non-empty string, got {_shown(value)}"
        )
    return value


def check_frames(meta: dict, path: Path) -> list[dict]:
    """``meta["frames"]``, checked: a non-empty list of objects, each with a non-empty
    ``file_path`` (and ``depth_file_path`` if present) and a finite 4x4 ``transform_matrix``.

    Raises:
        DatasetError: naming ``path`` and the frame.
    """
    if "frames" not in meta:
        raise DatasetError(f"{path}: missing key 'frames'")
    frames = meta["frames"]
    if not isinstance(frames, list) or not frames:
        raise DatasetError(f"{path}: 'frames' must be a non-empty list")
    for i, frame in enumerate(frames):
        if not isinstance(frame, dict):
            raise DatasetError(f"{path}: frame {i} is not a JSON object")
        for key in ("file_path", "transform_matrix"):
            if key not in frame:
                raise DatasetError(f"{path}: frame {i} is missing key '{key}'")
        for key in ("file_path", "depth_file_path"):
            if key in frame:
                non_empty_string(frame, key, path, f"frame {i}")
        as_matrix(frame["transform_matrix"], (4, 4), path, f"frame {i} 'transform_matrix'")
    return frames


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
            f"{path}: depth has shape {depth.shape}, image is {shape}{_by(named_by)}"
        )
    if not finite_float32(depth) or (depth < 0).any():
        raise DatasetError(f"{path}: depth must be finite and >= 0 (0: background){_by(named_by)}")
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
