"""Pinhole cameras and lens distortion, shared by the nerfstudio and Eyeful readers.

# Shapes: N views, H image height, W image width, C channels.

A ``Camera`` is pinhole intrinsics (f_x, f_y, c_x, c_y) in pixels. ddnerf puts the centre of
pixel (u, v) at (u + ½, v + ½) (COLMAP's convention, and that of ``views``), so the image
spans [0, W] x [0, H] and resampling it by (s_x, s_y) scales all four values
(``scale_camera``). A ``Lens`` is the distortion between that pinhole camera and the pixels on
disk, in OpenCV's models and coefficient order; ``undistort`` resamples an image into the ideal
pinhole camera with the same intrinsics.

OpenCV puts the centre of pixel (u, v) at (u, v), with whole numbers: the same principal point
is (c_x − ½, c_y − ½) in its coordinates, hence the ½-pixel shift whenever OpenCV is given
intrinsics.

``to_pinhole`` is the path of one RGBA image in a reader: scale the intrinsics to the image on
disk, undistort, composite over the background and shrink by ``downscale``. ``unique_names`` and
``build_views`` are the small assembly steps both readers share (the checks of metadata values,
``as_matrix`` and ``read_number``, are in ``blender`` with the other shared helpers).
"""

from __future__ import annotations

from pathlib import Path, PurePosixPath
from typing import NamedTuple

import cv2
import numpy as np

from ddnerf.data.readers.files import area_downscale, check_downscale, finite_float32
from ddnerf.data.views import DatasetError, Views

ASPECT_TOLERANCE = 0.02
"""Largest relative difference of the x and y scale factors between intrinsics and image."""

Camera = tuple[float, float, float, float]
"""(f_x, f_y, c_x, c_y) in pixels, pixel (u, v) centred at (u + ½, v + ½)."""


class Lens(NamedTuple):
    """Lens distortion in OpenCV's names and order.

    Attributes:
        model: "pinhole" (none), "opencv" with coefficients (k1, k2, p1, p2, k3) or "fisheye"
            (equidistant, ``cv2.fisheye``) with (k1, k2, k3, k4).
        coeffs: the coefficients of the model.
    """

    model: str
    coeffs: tuple[float, ...] = ()


def undistort(image: np.ndarray, camera: Camera, lens: Lens) -> np.ndarray:
    """Resample a float32 [H, W, C] image (C <= 4) into the ideal pinhole camera ``camera``.

    The output has the same intrinsics as the input. OpenCV centres pixel (u, v) at (u, v),
    not (u + ½, v + ½), so it is given the principal point (c_x − ½, c_y − ½). Output pixels
    that see outside the source are 0 (transparent for RGBA: background after compositing).
    """
    if lens.model == "pinhole" or not any(lens.coeffs):
        return image
    fx, fy, cx, cy = camera
    k = np.array([[fx, 0.0, cx - 0.5], [0.0, fy, cy - 0.5], [0.0, 0.0, 1.0]])
    coeffs = np.asarray(lens.coeffs, dtype=np.float64)
    if lens.model == "opencv":
        return cv2.undistort(image, k, coeffs)
    return cv2.fisheye.undistortImage(image, k, coeffs, Knew=k)


def scale_camera(camera: Camera, sx: float, sy: float) -> Camera:
    """Intrinsics after resampling the image by (s_x, s_y): (s_x f_x, s_y f_y, s_x c_x, s_y c_y)."""
    fx, fy, cx, cy = camera
    return fx * sx, fy * sy, cx * sx, cy * sy


def _check_camera(camera: Camera, size: tuple[int, int], source: str) -> Camera:
    """``camera`` unless its values overflow float32 or its focal lengths are not positive."""
    if not (finite_float32(camera) and np.float32(camera[0]) > 0 and np.float32(camera[1]) > 0):
        shown = ", ".join(f"{x:.4g}" for x in camera)
        raise DatasetError(
            f"{source}: intrinsics (f_x, f_y, c_x, c_y) = ({shown}) for the {size[0]}x{size[1]} "
            "image need finite values and positive focal lengths"
        )
    return camera


def to_pinhole(
    path: Path,
    rgba: np.ndarray,
    camera: Camera,
    calib_size: tuple[float, float],
    lens: Lens,
    downscale: int,
    white_background: bool,
    source: str,
) -> tuple[np.ndarray, Camera]:
    """One RGBA image read from ``path`` as a pinhole image, shrunk by ``downscale``.

    The intrinsics are scaled from ``calib_size`` to the image, f_x, c_x by W / width and f_y,
    c_y by H / height; the image is undistorted into the pinhole camera of those intrinsics
    (``undistort``), composited, shrunk (``files.area_downscale``) and the intrinsics scaled
    per axis by new size / old size (1 / downscale when it divides). The image is resampled
    premultiplied, ``(a rgb, a)``, and composited as ``a rgb + (1 − a) b``
    (``files.composite``), so pixels that undistortion fills from outside the source become
    background (black, or white with ``white_background``).

    Args:
        camera: intrinsics for an image of ``calib_size`` = (width, height), both > 0.
        source: where the intrinsics come from, e.g. "path/cameras.json: camera '10/a'"; it
            starts the messages about them.

    Returns:
        (float32 [H // downscale, W // downscale, 3] image, its intrinsics).

    Raises:
        DatasetError: ``downscale`` exceeds the image size, the image's aspect ratio differs
            from ``calib_size``'s by more than ``ASPECT_TOLERANCE``, or the scaled intrinsics
            overflow float32 or have a focal length that is not positive.
    """
    h, w = rgba.shape[:2]
    check_downscale(path, (h, w), downscale)
    with np.errstate(over="ignore", invalid="ignore"):  # overflows: see _check_camera
        sx, sy = w / np.float64(calib_size[0]), h / np.float64(calib_size[1])
        aspect = sx / sy
    if np.isfinite(aspect) and abs(aspect - 1.0) > ASPECT_TOLERANCE:
        raise DatasetError(
            f"{source}: intrinsics are for a {calib_size[0]:g}x{calib_size[1]:g} image but "
            f"{path.name} is {w}x{h}; the aspect ratios differ"
        )
    camera = _check_camera(scale_camera(camera, float(sx), float(sy)), (w, h), source)
    alpha = rgba[..., 3:]
    pm = undistort(np.concatenate([rgba[..., :3] * alpha, alpha], axis=-1), camera, lens)
    rgb = pm[..., :3] + (1.0 - pm[..., 3:]) if white_background else pm[..., :3]
    rgb = area_downscale(np.ascontiguousarray(rgb, dtype=np.float32), downscale)
    small = scale_camera(camera, rgb.shape[1] / w, rgb.shape[0] / h)
    return rgb, _check_camera(small, (rgb.shape[1], rgb.shape[0]), source)


def unique_names(paths: list[PurePosixPath]) -> list[str]:
    """File stems; if two collide, relative paths without extension (with, if still)."""
    for names in (
        [p.stem for p in paths],
        [str(p.with_suffix("")) for p in paths],
        [str(p) for p in paths],
    ):
        if len(set(names)) == len(names):
            return names
    raise ValueError("paths are not unique")


def build_views(
    images: list[np.ndarray],
    cameras: list[Camera],
    poses: list[np.ndarray],
    names: list[str],
    files: list[Path],
    near: float,
    far: float,
) -> Views:
    """Views with per-view intrinsics; ``file_bytes`` from the sizes of ``files``."""
    intrinsics = np.asarray(cameras, dtype=np.float32)
    height, width = images[0].shape[:2]
    return Views(
        images=np.stack(images).astype(np.float32),
        poses=np.stack(poses).astype(np.float32),
        focal=float(intrinsics[0, 0]),
        height=height,
        width=width,
        near=float(near),
        far=float(far),
        names=names,
        file_bytes=np.asarray([p.stat().st_size for p in files], dtype=np.int64),
        intrinsics=intrinsics,
    )
