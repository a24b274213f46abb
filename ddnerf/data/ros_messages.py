"""Decoding ROS messages into arrays: images, depth, camera calibration and poses.

# Shapes: H image height, W image width, N poses on a track.

The messages are the deserialised objects of the ``rosbags`` library (ROS 1 and ROS 2 give the
same fields, except CameraInfo's matrices: ``K``, ``D`` in ROS 1, ``k``, ``d`` in ROS 2).

Conventions (ROS REP 103 and REP 118):
    - An optical frame has x right, y down, z forward (OpenCV's camera); a body frame has x
      forward, y left, z up. ddnerf's Blender camera has x right, y up, z backwards, so
      ``c2w_blender = c2w_optical · diag(1, −1, −1, 1)`` and, for a body-frame pose,
      ``c2w_optical = c2w_body · R_bo`` with ``R_bo = [e_x_opt, e_y_opt, e_z_opt] =
      [[0, 0, 1], [−1, 0, 0], [0, −1, 0]]`` (columns: the optical axes in body coordinates).
    - Depth images: ``16UC1`` in millimetres, ``32FC1`` in metres; 0, NaN and ±inf mean no
      measurement and become 0.
    - CameraInfo's K counts pixel centres at integers (OpenCV); ddnerf's at u + ½, so
      ``c_x = K[0, 2] + ½`` and ``c_y = K[1, 2] + ½`` (``lens`` module doc).
"""

from __future__ import annotations

from typing import NamedTuple

import cv2
import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from ddnerf.data.lens import Camera, Lens
from ddnerf.data.views import DatasetError

COLOR_ENCODINGS = ("rgb8", "bgr8", "mono8", "rgba8", "bgra8")
DEPTH_ENCODINGS = ("16UC1", "mono16", "32FC1")
COMPRESSED_FORMATS = ("jpeg", "jpg", "png")
OPTICAL_TO_BLENDER = np.diag([1.0, -1.0, -1.0, 1.0])
BODY_TO_OPTICAL = np.array(
    [[0.0, 0.0, 1.0, 0.0], [-1.0, 0.0, 0.0, 0.0], [0.0, -1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]]
)
"""``R_bo`` of the module doc as a 4x4: an optical frame's axes in its body frame."""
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


def rigid(translation: object, rotation: object) -> np.ndarray:
    """float64 [4, 4] from a Vector3/Point ``(x, y, z)`` and a quaternion ``(x, y, z, w)``
    (normalised first)."""
    q = np.array([rotation.x, rotation.y, rotation.z, rotation.w], dtype=np.float64)
    out = np.eye(4)
    out[:3, :3] = Rotation.from_quat(q / np.linalg.norm(q)).as_matrix()
    out[:3, 3] = [translation.x, translation.y, translation.z]
    return out


POSE_TYPES = (
    "geometry_msgs/msg/PoseStamped",
    "geometry_msgs/msg/PoseWithCovarianceStamped",
    "nav_msgs/msg/Odometry",
    "geometry_msgs/msg/TransformStamped",
)


def pose_message(msg: object, msgtype: str) -> tuple[int, np.ndarray]:
    """(stamp ns, float64 [4, 4]) of a pose message of one of ``POSE_TYPES``."""
    if msgtype.endswith("TransformStamped"):
        return stamp_ns(msg.header), rigid(msg.transform.translation, msg.transform.rotation)
    pose = msg.pose if msgtype.endswith("PoseStamped") else msg.pose.pose
    return stamp_ns(msg.header), rigid(pose.position, pose.orientation)


class Track:
    """A rigid transform over time, sampled at sorted stamps.

    ``at(t)``: for ``t`` between samples ``t_0 ≤ t ≤ t_1`` with both within ``max_dt`` of t, the
    interpolation ``p = p_0 + s (p_1 − p_0)``, ``R = slerp(R_0, R_1, s)``, ``s = (t − t_0) /
    (t_1 − t_0)`` (exactly sample i when t = t_i); else the nearest sample when it is within
    ``max_dt``; else None.

    Args:
        stamps: int64 [N] nanoseconds (any order; equal stamps keep the last sample).
        matrices: float64 [N, 4, 4] rigid transforms.
    """

    def __init__(self, stamps: list[int], matrices: list[np.ndarray]) -> None:
        order = np.argsort(np.asarray(stamps, dtype=np.int64), kind="stable")
        t = np.asarray(stamps, dtype=np.int64)[order]
        keep = np.append(t[1:] != t[:-1], True)
        self.stamps = t[keep]
        self.matrices = np.asarray(matrices, dtype=np.float64).reshape(-1, 4, 4)[order][keep]
        self.rotations = Rotation.from_matrix(self.matrices[:, :3, :3]) if len(t) else None

    def __len__(self) -> int:
        return len(self.stamps)

    def at(self, t: int, max_dt_ns: int) -> np.ndarray | None:
        """The transform at stamp ``t`` (class doc), or None."""
        i = int(np.searchsorted(self.stamps, t))
        if i < len(self.stamps) and self.stamps[i] == t:
            return self.matrices[i].copy()
        before = i - 1 if i > 0 and t - self.stamps[i - 1] <= max_dt_ns else None
        after = i if i < len(self.stamps) and self.stamps[i] - t <= max_dt_ns else None
        if before is None or after is None:
            j = before if after is None else after
            return None if j is None else self.matrices[j].copy()
        t0, t1 = int(self.stamps[before]), int(self.stamps[after])
        s = (t - t0) / (t1 - t0)
        out = np.eye(4)
        slerp = Slerp([0.0, 1.0], self.rotations[[before, after]])
        out[:3, :3] = slerp([s]).as_matrix()[0]
        p0, p1 = self.matrices[before, :3, 3], self.matrices[after, :3, 3]
        out[:3, 3] = p0 + s * (p1 - p0)
        return out


class TfTree:
    """The frames of ``/tf`` and ``/tf_static``: per child frame its parent and its transform
    ``T_parent_child`` (a ``Track`` for /tf, one matrix for /tf_static).

    ``lookup(a, b, t)`` is ``T_a_b = T_r_a⁻¹ T_r_b`` through the frames' common ancestor r, each
    ``T_r_x`` the product of the edges from r down to x, dynamic edges taken at t.
    """

    def __init__(self) -> None:
        self.static: dict[str, tuple[str, np.ndarray]] = {}
        self.samples: dict[str, tuple[str, list[int], list[np.ndarray]]] = {}
        self.tracks: dict[str, tuple[str, Track]] = {}

    def add(self, msg: object, static: bool) -> None:
        """Add every TransformStamped of a TFMessage."""
        for tf in msg.transforms:
            child, parent = tf.child_frame_id.lstrip("/"), tf.header.frame_id.lstrip("/")
            matrix = rigid(tf.transform.translation, tf.transform.rotation)
            if static:
                self.static[child] = (parent, matrix)
            else:
                entry = self.samples.setdefault(child, (parent, [], []))
                entry[1].append(stamp_ns(tf.header))
                entry[2].append(matrix)

    def frames(self) -> set[str]:
        """Every frame named as parent or child."""
        names = set(self.static) | set(self.samples)
        return names | {p for p, _ in self.static.values()} | {p for p, *_ in self.samples.values()}

    def _parent(self, frame: str) -> str | None:
        if frame in self.samples:
            return self.samples[frame][0]
        return self.static[frame][0] if frame in self.static else None

    def chain(self, frame: str) -> list[str]:
        """``frame``, its parent, ..., up to the root (a cycle stops at its first repeat)."""
        out = [frame]
        while (parent := self._parent(out[-1])) is not None and parent not in out:
            out.append(parent)
        return out

    def _edge(self, child: str, t: int, max_dt_ns: int) -> np.ndarray | None:
        if child in self.samples:
            if child not in self.tracks:
                parent, stamps, mats = self.samples[child]
                self.tracks[child] = (parent, Track(stamps, mats))
            return self.tracks[child][1].at(t, max_dt_ns)
        return self.static[child][1]

    def _from_ancestor(self, chain: list[str], t: int, max_dt_ns: int) -> np.ndarray | None:
        """``T_r_x`` for ``chain = [x, ..., child of r]``."""
        out = np.eye(4)
        for child in chain:
            edge = self._edge(child, t, max_dt_ns)
            if edge is None:
                return None
            out = edge @ out
        return out

    def connected(self, a: str, b: str) -> bool:
        """Whether frames a and b share an ancestor."""
        return bool(set(self.chain(a)) & set(self.chain(b)))

    def lookup(self, a: str, b: str, t: int, max_dt_ns: int) -> np.ndarray | None:
        """``T_a_b`` at stamp t (class doc); None when a dynamic edge has no sample near t or the
        frames are not connected."""
        ca, cb = self.chain(a), self.chain(b)
        common = next((f for f in ca if f in cb), None)
        if common is None:
            return None
        ta = self._from_ancestor(ca[: ca.index(common)], t, max_dt_ns)
        tb = self._from_ancestor(cb[: cb.index(common)], t, max_dt_ns)
        return None if ta is None or tb is None else np.linalg.solve(ta, tb)
