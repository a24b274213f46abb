"""Reading and checking the files of a scene on disk, shared by every reader: JSON, images and
``.npy`` arrays read with one ``DatasetError`` line naming the file, numbers and matrices
checked to fit float32, a frame list checked, images composited and shrunk by area averaging.

# Shapes: H image height, W image width, d downscale factor.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import cv2
import numpy as np

from ddnerf.data.views import DatasetError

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
        raise DatasetError(f"{path}: {what} file does not exist{by_note(named_by)}")


def by_note(named_by: str | None) -> str:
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
            f"{path}: image could not be decoded (truncated or not an image){by_note(named_by)}"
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
        raise DatasetError(
            f"{path}: {what} file could not be read ({err}){by_note(named_by)}"
        ) from err
    if not isinstance(arr, np.ndarray):  # an .npz archive
        raise DatasetError(f"{path}: {what} file is not a single .npy array{by_note(named_by)}")
    if arr.dtype.kind not in "biuf":
        raise DatasetError(
            f"{path}: {what} file holds {arr.dtype} values, not real numbers{by_note(named_by)}"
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


ROTATION_TOLERANCE = 1e-3
"""Largest ``|RᵀR − I|`` entry and ``|det R − 1|`` accepted for a pose's rotation."""

def check_pose(c2w: np.ndarray, path: Path, where: str) -> None:
    """A rigid camera-to-world: finite in float32, rotation with ``|RᵀR − I|, |det R − 1| ≤ 1e-3``,
    last row 0 0 0 1.

    Raises:
        DatasetError: naming ``path`` and ``where`` (the line).
    """
    if not finite_float32(c2w):
        raise DatasetError(f"{path}: {where}: pose has non-finite values (or beyond float32)")
    rot = c2w[:3, :3]
    ortho = float(np.abs(rot.T @ rot - np.eye(3)).max())
    det = float(np.linalg.det(rot))
    if ortho > ROTATION_TOLERANCE or abs(det - 1.0) > ROTATION_TOLERANCE:
        raise DatasetError(
            f"{path}: {where}: pose's 3x3 block is not a rotation (det {det:.6g}, "
            f"max |RᵀR − I| {ortho:.3g}, tolerance {ROTATION_TOLERANCE})"
        )
    if np.abs(c2w[3] - [0.0, 0.0, 0.0, 1.0]).max() > ROTATION_TOLERANCE:
        raise DatasetError(f"{path}: {where}: pose's last row is not 0 0 0 1")


def read_depth(path: Path, scale: float | None) -> np.ndarray:
    """A uint16 depth PNG in metres, ``value / scale``, float32 [H, W] (0: no measurement); with
    ``scale`` None the uint16 values as read.

    Raises:
        DatasetError: the file does not decode or is not single-channel 16 bit.
    """
    require_file(path, "depth")
    raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if raw is None:
        raise DatasetError(f"{path}: depth image could not be decoded (truncated or not a PNG)")
    if raw.dtype != np.uint16 or raw.ndim != 2:
        raise DatasetError(
            f"{path}: depth must be a single-channel 16-bit PNG, got {raw.dtype} {raw.shape}"
        )
    return raw if scale is None else (raw.astype(np.float64) / scale).astype(np.float32)


def read_colour_u8(path: Path) -> np.ndarray:
    """An 8-bit colour image as uint8 RGB [H, W, 3] (grey repeated, alpha dropped).

    Raises:
        DatasetError: the file does not decode or is not 8 bit.
    """
    require_file(path, "image")
    raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if raw is None:
        raise DatasetError(f"{path}: image could not be decoded (truncated or not an image)")
    if raw.dtype != np.uint8:
        raise DatasetError(f"{path}: a frame store keeps 8-bit colour, this image is {raw.dtype}")
    if raw.ndim == 2:
        return np.repeat(raw[..., None], 3, axis=-1)
    return np.ascontiguousarray(raw[..., 2::-1])


def crop_to_multiple(image: np.ndarray, factor: int) -> np.ndarray:
    """The top-left ``(⌊H/d⌋ d, ⌊W/d⌋ d)`` of an image, so that d divides its size."""
    h, w = image.shape[0] // factor * factor, image.shape[1] // factor * factor
    return image[:h, :w]


def downscale_nearest(depth: np.ndarray, factor: int) -> np.ndarray:
    """Depth of the pixel nearest each d x d block's centre: ``z'[v, u] = z[d v + ⌊d/2⌋, d u +
    ⌊d/2⌋]`` (exactly the centre for odd d, ½ pixel right of and below it for even d), so no
    depth is ever averaged across an edge. The size is floored (``crop_to_multiple``)."""
    half = factor // 2
    return np.ascontiguousarray(crop_to_multiple(depth, factor)[half::factor, half::factor])
