"""Reader for nerfstudio / instant-ngp scenes (one ``transforms.json``).

# Shapes: N frames, H image height, W image width.

On disk::

    root/transforms.json   {"fl_x": 1200.0, "fl_y": 1200.0, "cx": 960.0, "cy": 540.0,
                            "w": 1920, "h": 1080, "camera_model": "OPENCV", "k1": -0.1, ...,
                            "frames": [{"file_path": "images/frame_00001.png",
                                        "transform_matrix": 4x4, ...per-frame camera keys}],
                            "train_filenames": [...], "val_filenames": [...]}   (lists optional)
    root/images/frame_00001.png

Camera keys (``fl_x fl_y cx cy w h camera_angle_x camera_angle_y camera_model k1..k4 p1 p2``)
sit at the top level or in a frame, where they override the top level key by key (a frame
that changes w, h must restate cx, cy; a frame's fl_x or camera_angle_x replaces both of the top
level's, likewise for y). Intrinsics are pixels
of a ``w`` x ``h`` image whose pixel (u, v) is centred at (u + ½, v + ½) (COLMAP's convention,
and that of ``views``). instant-ngp may give ``camera_angle_x`` instead of ``fl_x``:
``f_x = ½ w / tan(½ camera_angle_x)`` (likewise y). Defaults: f_y = f_x, (c_x, c_y) =
(w/2, h/2), (w, h) = the image's size. ``transform_matrix`` is camera-to-world in the OpenGL
convention of ``views`` and is used as is. ``file_path`` is relative to root; without an image
extension, .png, .jpg and .jpeg are tried. Depth and mask paths are ignored.

What the reader does, per frame:

1. Scales the intrinsics from (w, h) to the image on disk: f_x, c_x by W / w; f_y, c_y by H / h.
2. Undistorts into the pinhole camera of the same intrinsics (``lens.undistort``):
   ``camera_model`` "OPENCV" (k1, k2, p1, p2, k3; also the default, as in nerfstudio; k4 is not
   part of it and is ignored with a warning) or "OPENCV_FISHEYE" (k1..k4). "PINHOLE",
   "SIMPLE_PINHOLE" or all-zero coefficients leave the image as is.
3. Composites RGBA over the background (``lens.to_pinhole``) and shrinks by ``downscale``
   (``area_downscale``), scaling the intrinsics per axis by new size / old size (1 / downscale
   when it divides).

Splits: when the file has ``train_filenames`` and ``test_filenames`` (else ``val_filenames``),
nerfstudio's lists of ``file_path`` strings, those frames; frames in neither are not read.
Otherwise frames 0, k, 2k, ... (k = ``hold_every``) are the test split and the rest train.
Both ways each split keeps the order of ``frames``.
"""

from __future__ import annotations

import logging
import posixpath
from dataclasses import dataclass
from pathlib import Path, PurePosixPath
from typing import NamedTuple

import numpy as np

from ddnerf.data.config import DatasetConfig, HoldOut, NearFar
from ddnerf.data.lens import Camera, Lens, build_views, to_pinhole, unique_names
from ddnerf.data.partition import hold_out
from ddnerf.data.readers.files import (
    check_frames,
    focal_from_angle,
    read_json,
    read_number,
    read_rgba,
    scene_folder,
)
from ddnerf.data.views import DatasetError, Views

log = logging.getLogger(__name__)

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")
CAMERA_MODELS = {
    "OPENCV": "opencv",
    "OPENCV_FISHEYE": "fisheye",
    "PINHOLE": "pinhole",
    "SIMPLE_PINHOLE": "pinhole",
}
"""nerfstudio ``camera_model`` -> ``Lens.model``."""
LENS_KEYS = {"opencv": ("k1", "k2", "p1", "p2", "k3"), "fisheye": ("k1", "k2", "k3", "k4")}


def read_transforms(path: Path) -> dict:
    """Parse ``transforms.json`` and check its frames (``files.check_frames``)."""
    meta = read_json(path, "transforms")
    check_frames(meta, path)
    return meta


def file_keys(file_path: str) -> set[str]:
    """Normalised spellings a split list may use for a frame: with and without a suffix added."""
    keys = {posixpath.normpath(file_path)}
    if PurePosixPath(file_path).suffix.lower() not in IMAGE_SUFFIXES:
        keys |= {posixpath.normpath(file_path + s) for s in IMAGE_SUFFIXES}
    return keys


def resolve_image(root: Path, file_path: str, named_by: str) -> str:
    """``file_path``, or ``file_path`` + the first of ``IMAGE_SUFFIXES`` that exists under ``root``
    when it has no image extension and does not exist as is.

    Raises:
        DatasetError: none of them exists; ``named_by`` says which frame names the file.
    """
    path = root / file_path
    if path.is_file() or path.suffix.lower() in IMAGE_SUFFIXES:
        return file_path
    for suffix in IMAGE_SUFFIXES:
        if (root / (file_path + suffix)).is_file():
            return file_path + suffix
    tried = ", ".join(path.name + s for s in IMAGE_SUFFIXES)
    raise DatasetError(
        f"{path}: image file does not exist (also tried {tried}; named by {named_by})"
    )


CAMERA_KEYS = ("w", "h", "fl_x", "fl_y", "camera_angle_x", "camera_angle_y", "cx", "cy")
CAMERA_KEYS += ("camera_model", "k1", "k2", "k3", "k4", "p1", "p2")


def frame_keys(meta: dict, frame: dict) -> dict:
    """A frame's camera keys over the top level's; a frame's ``fl_x`` or ``camera_angle_x``
    replaces both of the top level (likewise y)."""
    top = {k: meta[k] for k in CAMERA_KEYS if k in meta}
    for pair in (("fl_x", "camera_angle_x"), ("fl_y", "camera_angle_y")):
        if any(k in frame for k in pair):
            top = {k: v for k, v in top.items() if k not in pair}
    return top | {k: frame[k] for k in CAMERA_KEYS if k in frame}


def _number(keys: dict, key: str, default: float | None, where: str) -> float | None:
    return default if key not in keys else read_number(keys[key], f"{where} '{key}'")


def _focal(keys: dict, key: str, angle_key: str, size: float, where: str) -> float | None:
    """``keys[key]``, else ``½ size / tan(½ keys[angle_key])``, else None."""
    f = _number(keys, key, None, where)
    angle = _number(keys, angle_key, None, where)
    if f is None and angle is not None:
        f = focal_from_angle(angle, size, f"{where} '{angle_key}'")
    if f is not None and f <= 0.0:
        raise DatasetError(f"{where} '{key}' = {f} must be positive")
    return f


def frame_camera(keys: dict, image_size: tuple[int, int], where: str) -> tuple[Camera, tuple, Lens]:
    """(intrinsics, the (w, h) they are for, lens) from a frame's ``frame_keys``.

    ``image_size`` (W, H) is the default (w, h); ``where`` starts every error message.
    """
    w, h = (_number(keys, k, float(s), where) for k, s in zip(("w", "h"), image_size))
    if w <= 0 or h <= 0:
        raise DatasetError(f"{where} image size w={w:g}, h={h:g} must be positive")
    fx = _focal(keys, "fl_x", "camera_angle_x", w, where)
    if fx is None:
        raise DatasetError(f"{where} has no 'fl_x' or 'camera_angle_x' (nor has the top level)")
    fy = _focal(keys, "fl_y", "camera_angle_y", h, where) or fx
    camera = (fx, fy, _number(keys, "cx", 0.5 * w, where), _number(keys, "cy", 0.5 * h, where))
    name = keys.get("camera_model", "OPENCV")
    if not isinstance(name, str) or name not in CAMERA_MODELS:
        raise DatasetError(
            f"{where} camera_model {name!r} is not supported; valid: {sorted(CAMERA_MODELS)}"
        )
    model = CAMERA_MODELS[name]
    coeffs = tuple(_number(keys, k, 0.0, where) for k in LENS_KEYS.get(model, ()))
    return camera, (w, h), Lens(model, coeffs)


def split_indices(meta: dict, keys: list[set[str]], hold_every: int, path: Path) -> tuple:
    """(train, test) frame indices by the rule of the module doc; ``keys[i]``: frame i's paths."""
    test_key = next((k for k in ("test_filenames", "val_filenames") if k in meta), None)
    if "train_filenames" in meta and test_key:
        index = {key: i for i, ks in enumerate(keys) for key in ks}
        train, test = (_listed(meta, k, index, path) for k in ("train_filenames", test_key))
    else:
        train, test = (idx.tolist() for idx in hold_out(len(keys), hold_every))
    for split, idx in (("train", train), ("test", test)):
        if not idx:
            raise DatasetError(
                f"{path}: the {split} split is empty ({len(keys)} frames, "
                f"{test_key or f'hold_every={hold_every}'})"
            )
    return train, test


def _listed(meta: dict, key: str, index: dict[str, int], path: Path) -> list[int]:
    names = meta[key]
    if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
        raise DatasetError(f"{path}: '{key}' must be a list of file paths")
    missing = [n for n in names if posixpath.normpath(n) not in index]
    if missing:
        raise DatasetError(f"{path}: '{key}' names {missing[0]!r}, not the file_path of a frame")
    return sorted({index[posixpath.normpath(n)] for n in names})


class Frame(NamedTuple):
    """One frame as read: ``file_path`` with the suffix found, the pinhole image and camera."""

    file_path: str
    image: np.ndarray
    camera: Camera
    disk_shape: tuple[int, int]
    ignored_k4: bool


def read_frame(root: Path, meta: dict, i: int, downscale: int, white_background: bool) -> Frame:
    """Frame i of ``transforms.json`` through steps 1-3 of the module doc."""
    named_by = f"frame {i} of transforms.json"
    file_path = resolve_image(root, meta["frames"][i]["file_path"], named_by)
    rgba = read_rgba(root / file_path, named_by)
    keys = frame_keys(meta, meta["frames"][i])
    where = f"{root / 'transforms.json'}: frame {i}"
    camera, calib, lens = frame_camera(keys, (rgba.shape[1], rgba.shape[0]), where)
    ignored = lens.model == "opencv" and bool(_number(keys, "k4", 0.0, where))
    rgb, camera = to_pinhole(
        root / file_path, rgba, camera, calib, lens, downscale, white_background, where
    )
    return Frame(file_path, rgb, camera, rgba.shape[:2], ignored)


def _same_file(a: str, b: str) -> bool:
    return posixpath.normpath(a) == posixpath.normpath(b)


def load_nerfstudio(
    root: str | Path,
    downscale: int = 1,
    hold_every: int = 8,
    white_background: bool = False,
    near: float = 0.1,
    far: float = 10.0,
) -> tuple[Views, Views]:
    """Load a nerfstudio / instant-ngp scene as (train, test) views (see the module doc).

    Args:
        root: scene folder holding ``transforms.json``.
        downscale: integer factor >= 1 by which images are shrunk.
        hold_every: without split lists, every such frame (0, k, 2k, ...) is a test view.
        white_background: composite RGBA images on white (True) or black (False).
        near, far: sampling bounds stored in the views, scene units.

    Raises:
        DatasetError: missing or malformed ``transforms.json`` (frames, matrices, intrinsics,
            camera model, split lists, two frames naming one image), missing or undecodable
            images, images of different sizes, or an empty split.
    """
    root = scene_folder(root, downscale)
    path = root / "transforms.json"
    meta = read_transforms(path)
    frames = meta["frames"]
    normed = [posixpath.normpath(f["file_path"]) for f in frames]
    if len(set(normed)) < len(normed):
        dup = next(n for n in normed if normed.count(n) > 1)
        raise DatasetError(f"{path}: several frames have the file_path {dup!r}")
    train, test = split_indices(meta, [file_keys(f["file_path"]) for f in frames], hold_every, path)
    used = sorted(set(train) | set(test))

    read: list[Frame] = []
    for i in used:
        frame = read_frame(root, meta, i, int(downscale), white_background)
        same = [k for k, f in zip(used, read) if _same_file(f.file_path, frame.file_path)]
        if same:  # e.g. "images/a" and "images/a.png"
            raise DatasetError(
                f"{path}: frames {same[0]} and {i} name the same image {frame.file_path!r}"
            )
        if read and frame.disk_shape != read[0].disk_shape:
            raise DatasetError(
                f"{root / frame.file_path}: image size {frame.disk_shape} differs from "
                f"{read[0].disk_shape} of {root / read[0].file_path}"
            )
        read.append(frame)
    k4 = sum(f.ignored_k4 for f in read)
    if k4:
        log.warning("%s: k4 of %d OPENCV frame(s) ignored (not in the model)", path, k4)
    rel = [f.file_path for f in read]
    poses = [np.asarray(frames[i]["transform_matrix"], dtype=np.float64) for i in used]
    names = unique_names([PurePosixPath(posixpath.normpath(r)) for r in rel])
    images, cameras = [f.image for f in read], [f.camera for f in read]
    views = build_views(images, cameras, poses, names, [root / r for r in rel], near, far)
    pos = {i: k for k, i in enumerate(used)}
    return views.subset([pos[i] for i in train]), views.subset([pos[i] for i in test])


@dataclass
class NerfstudioConfig(DatasetConfig, NearFar, HoldOut):
    """A nerfstudio / instant-ngp ``transforms.json`` capture (``dataset=nerfstudio``); without
    split lists, every ``hold_every``-th image is a test view."""

    name: str = "nerfstudio"


def read(cfg: NerfstudioConfig, cache_dir: Path) -> tuple[Views, Views]:
    """(train, test) of the capture at ``cfg.root``."""
    return load_nerfstudio(
        cfg.root, cfg.downscale, cfg.hold_every, cfg.white_background, cfg.near, cfg.far
    )
