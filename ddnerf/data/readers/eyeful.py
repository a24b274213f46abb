"""Reader for the VR-NeRF "Eyeful Tower" layout (``cameras.json``, ``splits.json``, JPEGs).

# Shapes: N images, H image height, W image width.

On disk::

    root/cameras.json   {"KRT": [{"cameraId": "10/10_DSC0001", "K": 3x3, "T": 4x4,
                                  "width": 5784, "height": 8660,
                                  "distortionModel": "RadialAndTangential",
                                  "distortion": [k1, k2, p1, p2, k3]}, ...]}
    root/splits.json    {"train": [cameraId, ...], "test": [cameraId, ...]}
    root/images-jpeg-2k/10/10_DSC0001.jpg    also images-jpeg-1k/, -4k/ and images-jpeg/ (full)

One ``KRT`` entry per image. ``K`` and ``T`` are written column-major: each nested list is the
transpose of its matrix. ``K`` = [[f_x, 0, c_x], [0, f_y, c_y], [0, 0, 1]] is for the
full-resolution ``width`` x ``height`` image (portrait, about 8K). ``T`` maps world to camera
coordinates with OpenCV camera axes (x right, y down, z forward). The world is right-handed,
y up, the floor at y = 0, in metres.

What the reader does, per image:

1. Intrinsics: K scaled per axis by the image on disk over (``width``, ``height``), then by the
   ``downscale`` (``lens.to_pinhole``).
2. Pose: the camera-to-world matrix is T⁻¹. Negating its camera y and z columns turns the
   OpenCV camera into the OpenGL one of ``views`` (y up, looking down −z). The world is then
   relabelled z-up, as ddnerf's partitions expect (azimuths in the x-y plane): new (x, y, z) =
   old (z, x, y), i.e. rows [2, 0, 1] of the 3x4 part. A cyclic relabelling is a rotation, so
   the world stays right-handed, lengths stay metres and the floor becomes z = 0. nerfstudio's
   Eyeful converter makes the same two changes.
3. Lens: "RadialAndTangential" (Eyeful v2, pinhole) coefficients [k1, k2, p1, p2, k3] go to
   ``cv2.undistort``; "Fisheye" (v1, equidistant) [k1, k2, k3, _, _, _, p1, p2] to
   ``cv2.fisheye`` as (k1, k2, k3, 0). That model has no tangential terms: nonzero p1, p2 are
   dropped with a warning. Either way the image is resampled into the pinhole camera K (a v1
   fisheye view keeps the field of view of that pinhole camera, not its whole circle).

Only the JPEG folders are read (``<cameraId>.jpg``); the HDR ``images-2k/`` EXRs are not.

Splits: the images ``splits.json`` lists (all images of one rig camera are test views: 5 on
v1, 17 on v2), each split in ``cameras.json`` order. Images in neither are not read.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path, PurePosixPath

import numpy as np

from ddnerf.data.config import DatasetConfig, NearFar
from ddnerf.data.lens import Lens, build_views, to_pinhole, unique_names
from ddnerf.data.readers.files import (
    as_matrix,
    finite_float32,
    read_json,
    read_number,
    read_rgba,
    scene_folder,
)
from ddnerf.data.views import DatasetError, Views

log = logging.getLogger(__name__)

IMAGE_FOLDERS = ("images-jpeg-1k", "images-jpeg-2k", "images-jpeg-4k", "images-jpeg")
"""The JPEG folders, smallest first (1k: 684x1024, 2k: 1368x2048, 4k: 2736x4096, ~8K)."""
KRT_KEYS = ("cameraId", "K", "T", "width", "height", "distortionModel", "distortion")


def eyeful_pose(w2c: np.ndarray) -> np.ndarray:
    """[4, 4] Eyeful world-to-camera (OpenCV, y-up world) -> camera-to-world of ``views`` (z-up).

    ``c2w = T⁻¹`` with columns 1, 2 negated, then rows [2, 0, 1] (step 2 of the module doc).
    """
    c2w = np.linalg.inv(w2c)
    c2w[:3, 1:3] *= -1.0
    out = np.eye(4)
    out[:3] = c2w[[2, 0, 1]]
    return out


def eyeful_lens(model: object, coeffs: list[float], where: str) -> tuple[Lens, bool]:
    """(the lens of a ``distortionModel`` and its coefficients, whether p1, p2 were dropped)."""
    if model == "RadialAndTangential":
        if len(coeffs) not in (4, 5):
            raise DatasetError(f"{where} has {len(coeffs)} distortion coefficients, need 4 or 5")
        return Lens("opencv", tuple(coeffs) + (0.0,) * (5 - len(coeffs))), False
    if model == "Fisheye":
        if len(coeffs) < 3:
            raise DatasetError(f"{where} has {len(coeffs)} distortion coefficients, need >= 3")
        return Lens("fisheye", (*coeffs[:3], 0.0)), any(coeffs[6:8])
    raise DatasetError(
        f"{where} has distortionModel {model!r}; valid: 'Fisheye', 'RadialAndTangential'"
    )


def read_cameras(path: Path) -> dict[str, dict]:
    """``cameras.json`` as cameraId -> its KRT entry, in file order, each key checked present."""
    krt = read_json(path, "cameras").get("KRT")
    if not isinstance(krt, list) or not krt:
        raise DatasetError(f"{path}: 'KRT' must be a non-empty list")
    cameras: dict[str, dict] = {}
    for i, cam in enumerate(krt):
        missing = [k for k in KRT_KEYS if not isinstance(cam, dict) or k not in cam]
        if missing:
            raise DatasetError(f"{path}: KRT entry {i} is missing key '{missing[0]}'")
        cid = cam["cameraId"]
        if not isinstance(cid, str) or not cid or cid in cameras:
            raise DatasetError(f"{path}: KRT entry {i} has a repeated or empty cameraId {cid!r}")
        cameras[cid] = cam
    return cameras


def read_splits(path: Path, cameras: dict[str, dict], cameras_path: Path) -> list[set[str]]:
    """The (train, test) sets of cameraIds of ``splits.json``, checked against ``cameras``."""
    meta = read_json(path, "splits")
    out = []
    for split in ("train", "test"):
        ids = meta.get(split)
        if not isinstance(ids, list) or not ids or not all(isinstance(c, str) for c in ids):
            raise DatasetError(f"{path}: '{split}' must be a non-empty list of cameraIds")
        unknown = [c for c in ids if c not in cameras]
        if unknown:
            raise DatasetError(f"{path}: '{split}' names {unknown[0]!r}, not in {cameras_path}")
        out.append(set(ids))
    return out


def find_folder(root: Path, images: str | None) -> Path:
    """``root / images``, or the smallest of ``IMAGE_FOLDERS`` present when ``images`` is None."""
    if images is not None:
        if not (root / images).is_dir():
            raise DatasetError(f"{root / images}: image folder does not exist")
        return root / images
    for name in IMAGE_FOLDERS:
        if (root / name).is_dir():
            return root / name
    raise DatasetError(f"{root}: no image folder; expected one of {', '.join(IMAGE_FOLDERS)}")


def camera_geometry(cam: dict, path: Path) -> tuple[tuple, tuple, np.ndarray, Lens, bool]:
    """Intrinsics (f_x, f_y, c_x, c_y), their (width, height), camera-to-world, lens and whether
    p1, p2 were dropped, of a KRT entry of ``cameras.json`` at ``path``."""
    what = f"camera {cam['cameraId']!r}"
    k = as_matrix(cam["K"], (3, 3), path, f"{what} 'K'").T
    t = as_matrix(cam["T"], (4, 4), path, f"{what} 'T'").T
    size = tuple(read_number(cam[key], f"{path}: {what} '{key}'") for key in ("width", "height"))
    if min(size) <= 0:
        raise DatasetError(f"{path}: {what} 'width' and 'height' must be positive, got {size}")
    if k[0, 0] <= 0 or k[1, 1] <= 0:
        raise DatasetError(f"{path}: {what} 'K' has non-positive focal lengths")
    if not np.linalg.cond(t) <= 1e12:  # also nan, from an overflow
        raise DatasetError(f"{path}: {what} 'T' is singular")
    c2w = eyeful_pose(t)
    if not finite_float32(c2w):
        raise DatasetError(f"{path}: {what} 'T' has an inverse beyond float32")
    try:
        coeffs = np.asarray(cam["distortion"], dtype=np.float64)
    except (TypeError, ValueError, OverflowError):  # OverflowError: an int beyond float range
        coeffs = np.full(1, np.nan)
    if coeffs.ndim != 1 or not np.isfinite(coeffs).all():
        raise DatasetError(f"{path}: {what} 'distortion' must be a list of finite numbers")
    lens, dropped = eyeful_lens(cam["distortionModel"], coeffs.tolist(), f"{path}: {what}")
    return (k[0, 0], k[1, 1], k[0, 2], k[1, 2]), size, c2w, lens, dropped


def load_eyeful(
    root: str | Path,
    images: str | None = None,
    downscale: int = 1,
    white_background: bool = False,
    near: float = 0.1,
    far: float = 8.0,
) -> tuple[Views, Views]:
    """Load an Eyeful Tower scene as (train, test) views (see the module doc).

    Args:
        root: scene folder holding ``cameras.json``, ``splits.json`` and the image folders.
        images: image folder under root, e.g. "images-jpeg-2k"; None: the smallest present.
        downscale: integer factor >= 1 by which the images read are shrunk further.
        white_background: composite RGBA images on white (Eyeful JPEGs have no alpha).
        near, far: sampling bounds stored in the views, in metres.

    Raises:
        DatasetError: missing or malformed ``cameras.json`` / ``splits.json``, a split naming
            an unknown cameraId, a missing image folder or image, non-finite K or T, singular T,
            an unknown distortion model, or images of different sizes.
    """
    root = scene_folder(root, downscale)
    cameras_path = root / "cameras.json"
    cameras = read_cameras(cameras_path)
    train_ids, test_ids = read_splits(root / "splits.json", cameras, cameras_path)
    folder = find_folder(root, images)
    ids = [cid for cid in cameras if cid in train_ids or cid in test_ids]

    out, intrinsics, poses, files, dropped, first = [], [], [], [], 0, None
    for cid in ids:
        camera, size, c2w, lens, lost = camera_geometry(cameras[cid], cameras_path)
        path = folder / f"{cid}.jpg"
        rgba = read_rgba(path, f"camera {cid!r} of {cameras_path.name}")
        if first is not None and rgba.shape[:2] != first:
            raise DatasetError(f"{path}: image size {rgba.shape[:2]} differs from {first}")
        first = rgba.shape[:2]
        source = f"{cameras_path}: camera {cid!r}"
        rgb, camera = to_pinhole(
            path, rgba, camera, size, lens, int(downscale), white_background, source
        )
        out.append(rgb)
        intrinsics.append(camera)
        poses.append(c2w)
        files.append(path)
        dropped += lost
    if dropped:
        log.warning("%s: p1, p2 of %d fisheye image(s) ignored", cameras_path, dropped)
    names = unique_names([PurePosixPath(f"{cid}.jpg") for cid in ids])
    views = build_views(out, intrinsics, poses, names, files, near, far)
    train = [k for k, cid in enumerate(ids) if cid in train_ids]
    test = [k for k, cid in enumerate(ids) if cid in test_ids]
    return views.subset(train), views.subset(test)


@dataclass
class EyefulConfig(DatasetConfig, NearFar):
    """A VR-NeRF Eyeful Tower capture, ``cameras.json`` + ``splits.json`` (``dataset=eyeful``).

    Attributes:
        images: image folder under root, e.g. "images-jpeg-2k"; null picks the smallest JPEG
            folder present (see ``IMAGE_FOLDERS``).
    """

    name: str = "eyeful"
    images: str | None = None


def read(cfg: EyefulConfig, cache_dir: Path) -> tuple[Views, Views]:
    """(train, test) of the capture at ``cfg.root``, split by its ``splits.json``."""
    return load_eyeful(cfg.root, cfg.images, cfg.downscale, cfg.white_background, cfg.near, cfg.far)
