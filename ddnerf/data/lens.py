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
disk, undistort, composite over the background and shrink by ``downscale``. ``as_matrix``,
``unique_names`` and ``build_views`` are the small checks and assembly both readers share.
"""

from __future__ import annotations

from pathlib import Path, PurePosixPath
from typing import NamedTuple

import cv2
import numpy as np

from ddnerf.data.blender import area_downscale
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


def to_pinhole(
    path: Path,
    rgba: np.ndarray,
    camera: Camera,
    calib_size: tuple[float, float],
    lens: Lens,
    downscale: int,
    white_background: bool,
) -> tuple[np.ndarray, Camera]:
    """One RGBA image read from ``path`` as a pinhole image, shrunk by ``downscale``.

    The intrinsics are scaled from ``calib_size`` to the image, f_x, c_x by W / width and f_y,
    c_y by H / height; the image is undistorted into the pinhole camera of those intrinsics
    (``undistort``), composited, shrunk (``blender.area_downscale``) and the intrinsics scaled
    per axis by new size / old size (1 / downscale when it divides). The image is resampled
    premultiplied, ``(a rgb, a)``, and composited as ``a rgb + (1 − a) b``
    (``blender.composite``), so pixels that undistortion fills from outside the source become
    background (black, or white with ``white_background``).

    Args:
        camera: intrinsics for an image of ``calib_size`` = (width, height).

    Returns:
        (float32 [H // downscale, W // downscale, 3] image, its intrinsics).

    Raises:
        DatasetError: ``downscale`` exceeds the image size, or the image's aspect ratio differs
            from ``calib_size``'s by more than ``ASPECT_TOLERANCE``.
    """
    h, w = rgba.shape[:2]
    if min(h, w) < downscale:
        raise DatasetError(f"{path}: downscale {downscale} exceeds image size {(h, w)}")
    sx, sy = w / calib_size[0], h / calib_size[1]
    if abs(sx / sy - 1.0) > ASPECT_TOLERANCE:
        raise DatasetError(
            f"{path}: image is {w}x{h} but its intrinsics are for {calib_size[0]:g}x"
            f"{calib_size[1]:g}; the aspect ratios differ"
        )
    camera = scale_camera(camera, sx, sy)
    alpha = rgba[..., 3:]
    pm = undistort(np.concatenate([rgba[..., :3] * alpha, alpha], axis=-1), camera, lens)
    rgb = pm[..., :3] + (1.0 - pm[..., 3:]) if white_background else pm[..., :3]
    rgb = area_downscale(np.ascontiguousarray(rgb, dtype=np.float32), downscale)
    return rgb, scale_camera(camera, rgb.shape[1] / w, rgb.shape[0] / h)


def as_matrix(value: object, shape: tuple[int, int], path: Path, what: str) -> np.ndarray:
    """``value`` as a finite float64 matrix of ``shape``; else DatasetError naming ``what``."""
    try:
        m = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        m = None
    if m is None or m.shape != shape:
        raise DatasetError(f"{path}: {what} is not a {shape[0]}x{shape[1]} matrix of numbers")
    if not np.isfinite(m).all():
        raise DatasetError(f"{path}: {what} has non-finite values")
    return m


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
