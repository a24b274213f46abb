"""Decoding ROS messages into arrays: images, depth and camera calibration (poses: ``poses``).

# Shapes: H image height, W image width.

The messages are the deserialised objects of the ``rosbags`` library (ROS 1 and ROS 2 give the
same fields, except CameraInfo's matrices: ``K``, ``D`` in ROS 1, ``k``, ``d`` in ROS 2).

Conventions (ROS REP 118 and the CameraInfo documentation):
    - Depth images: ``16UC1`` in millimetres, ``32FC1`` in metres; 0, NaN and ±inf mean no
      measurement and become 0.
    - CameraInfo's K counts pixel centres at integers (OpenCV); ddnerf's at u + ½, so
      ``c_x = K[0, 2] + ½`` and ``c_y = K[1, 2] + ½`` (``lens`` module doc).
"""

from __future__ import annotations

from typing import NamedTuple

import cv2
import numpy as np

from ddnerf.data.lens import Camera, Lens
from ddnerf.data.views import DatasetError

COLOR_ENCODINGS = ("rgb8", "bgr8", "mono8", "rgba8", "bgra8")
DEPTH_ENCODINGS = ("16UC1", "mono16", "32FC1")
COMPRESSED_FORMATS = ("jpeg", "jpg", "png")
LENS_MODELS = {"plumb_bob": "opencv", "rational_polynomial": "opencv", "equidistant": "fisheye"}
"""CameraInfo ``distortion_model`` -> ``lens.Lens`` model (coefficients in the same order)."""


def stamp_ns(header: object) -> int:
    """A header's stamp in integer nanoseconds, ``sec · 10⁹ + nanosec``."""
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


def _rows(msg: object, channels: int, dtype: np.dtype, where: str) -> np.ndarray:
    """An Image's pixel array [H, W, channels], honouring ``step`` (row padding) and byte order."""
    itemsize = np.dtype(dtype).itemsize
    row = msg.width * channels * itemsize
    data = np.asarray(msg.data, dtype=np.uint8)
    if msg.step < row or data.size < msg.step * msg.height:
        raise DatasetError(
            f"{where}: image of {msg.width}x{msg.height} {msg.encoding} has step {msg.step} and "
            f"{data.size} bytes; it needs at least {row} bytes per row"
        )
    rows = data[: msg.step * msg.height].reshape(msg.height, msg.step)[:, :row]
    order = ">" if msg.is_bigendian else "<"
    pixels = np.ascontiguousarray(rows).view(np.dtype(dtype).newbyteorder(order))
    return pixels.reshape(msg.height, msg.width, channels).astype(dtype)


def decode_color(msg: object, msgtype: str, where: str) -> np.ndarray:
    """An Image (rgb8, bgr8, mono8, rgba8, bgra8) or CompressedImage (jpeg, png) as RGB uint8
    [H, W, 3]; alpha is dropped.

    Raises:
        DatasetError: naming ``where`` (bag and topic), for another encoding or format, or data
            that does not decode.
    """
    if msgtype.endswith("CompressedImage"):
        fmt = str(msg.format).lower()
        if not any(f in fmt for f in COMPRESSED_FORMATS) or "compresseddepth" in fmt:
            raise DatasetError(
                f"{where}: CompressedImage format {msg.format!r} is not supported (jpeg or png)"
            )
        bgr = cv2.imdecode(np.asarray(msg.data, dtype=np.uint8), cv2.IMREAD_COLOR)
        if bgr is None:
            raise DatasetError(f"{where}: CompressedImage ({msg.format}) does not decode")
        return np.ascontiguousarray(bgr[..., ::-1])
    enc = str(msg.encoding)
    if enc not in COLOR_ENCODINGS:
        raise DatasetError(
            f"{where}: colour encoding {enc!r} is not supported; supported: "
            f"{', '.join(COLOR_ENCODINGS)}"
        )
    channels = {"mono8": 1, "rgb8": 3, "bgr8": 3}.get(enc, 4)
    pixels = _rows(msg, channels, np.uint8, where)
    if channels == 1:
        return np.repeat(pixels, 3, axis=2)
    rgb = pixels[..., :3] if enc.startswith("rgb") else pixels[..., 2::-1]
    return np.ascontiguousarray(rgb)


def decode_depth(msg: object, msgtype: str, where: str) -> np.ndarray:
    """An Image of z-depth as float32 metres [H, W]: 16UC1 (or mono16) / 1000, 32FC1 as is;
    non-finite and negative values become 0 (no measurement).

    Raises:
        DatasetError: naming ``where``, for a CompressedImage or another encoding.
    """
    enc = str(getattr(msg, "encoding", ""))
    if msgtype.endswith("CompressedImage") or enc not in DEPTH_ENCODINGS:
        shown = f"format {msg.format!r}" if msgtype.endswith("CompressedImage") else repr(enc)
        raise DatasetError(
            f"{where}: depth {shown} is not supported; supported: sensor_msgs/Image with "
            "16UC1 (millimetres) or 32FC1 (metres)"
        )
    if enc == "32FC1":
        z = _rows(msg, 1, np.float32, where)[..., 0]
    else:
        z = _rows(msg, 1, np.uint16, where)[..., 0].astype(np.float64) / 1000.0
    z = np.where(np.isfinite(z) & (z > 0), z, 0.0)
    return z.astype(np.float32)


class Calibration(NamedTuple):
    """A CameraInfo: pinhole intrinsics (ddnerf's pixel centres), lens distortion, image size."""

    camera: Camera
    lens: Lens
    size: tuple[int, int]


def read_calibration(msg: object, where: str) -> Calibration:
    """Intrinsics, distortion and (width, height) of a CameraInfo (module doc for c_x, c_y).

    Raises:
        DatasetError: naming ``where``, for a zero image size, non-positive focal lengths, binning
            or a region of interest (not supported), or a distortion model other than plumb_bob,
            rational_polynomial and equidistant with non-zero coefficients.
    """
    k = np.asarray(getattr(msg, "k", getattr(msg, "K", None)), dtype=np.float64).reshape(-1)
    d = np.asarray(getattr(msg, "d", getattr(msg, "D", None)), dtype=np.float64).reshape(-1)
    size = (int(msg.width), int(msg.height))
    if k.size != 9 or min(size) < 1 or not np.isfinite(k).all() or k[0] <= 0 or k[4] <= 0:
        raise DatasetError(
            f"{where}: CameraInfo needs a size and K with positive focal lengths; got "
            f"{size[0]}x{size[1]}, K = {k.tolist()}"
        )
    roi = msg.roi
    if max(msg.binning_x, msg.binning_y) > 1 or roi.width or roi.height or roi.x_offset:
        raise DatasetError(
            f"{where}: CameraInfo with binning or a region of interest is not supported"
        )
    camera = (float(k[0]), float(k[4]), float(k[2]) + 0.5, float(k[5]) + 0.5)
    model = str(msg.distortion_model)
    if not d.size or not d.any():
        return Calibration(camera, Lens("pinhole"), size)
    if model not in LENS_MODELS:
        raise DatasetError(
            f"{where}: distortion model {model!r} is not supported; supported: "
            f"{', '.join(LENS_MODELS)}"
        )
    return Calibration(camera, Lens(LENS_MODELS[model], tuple(float(x) for x in d)), size)


def undistort_depth(depth: np.ndarray, camera: Camera, lens: Lens) -> np.ndarray:
    """A float32 [H, W] depth map resampled into the ideal pinhole camera, nearest neighbour, so
    no depth is averaged across an edge (colour goes through ``lens.undistort``); pixels that see
    outside the source are 0."""
    if lens.model == "pinhole" or not any(lens.coeffs):
        return depth
    fx, fy, cx, cy = camera
    k = np.array([[fx, 0.0, cx - 0.5], [0.0, fy, cy - 0.5], [0.0, 0.0, 1.0]])
    coeffs, size = np.asarray(lens.coeffs, dtype=np.float64), depth.shape[::-1]
    if lens.model == "fisheye":
        maps = cv2.fisheye.initUndistortRectifyMap(k, coeffs, np.eye(3), k, size, cv2.CV_32FC1)
    else:
        maps = cv2.initUndistortRectifyMap(k, coeffs, np.eye(3), k, size, cv2.CV_32FC1)
    return cv2.remap(depth, maps[0], maps[1], cv2.INTER_NEAREST, borderValue=0.0)
