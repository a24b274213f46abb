"""One bag's frames: each colour image matched with a pose and a depth image, decoded,
undistorted and downscaled (the steps are described in ``bag``'s module doc).

# Shapes: N frames, H image height, W image width.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple

import numpy as np

from ddnerf.data.lens import undistort
from ddnerf.data.readers.files import (
    area_downscale,
    check_pose,
    crop_to_multiple,
    downscale_nearest,
)
from ddnerf.data.ros.io import BagMessages, Ref, read_messages, read_selected
from ddnerf.data.ros.messages import (
    Calibration,
    decode_color,
    decode_depth,
    read_calibration,
    undistort_depth,
)
from ddnerf.data.ros.poses import BODY_TO_OPTICAL, Track
from ddnerf.data.ros.topics import BagTopics
from ddnerf.data.views import DatasetError

log = logging.getLogger("ddnerf")


class BagFrames(NamedTuple):
    """One bag's frames after matching and decoding, in stamp order: images float32 [N, H, W, 3],
    depths float32 [N, H, W] or None, OpenCV camera-to-world float64 [N, 4, 4], intrinsics
    (f_x, f_y, c_x, c_y) of the downscaled images, stamps int64 [N] ns, message bytes [N], and
    each frame's position among the bag's colour images in stamp order (skipped ones count)."""

    images: np.ndarray
    depths: np.ndarray | None
    poses: np.ndarray
    camera: tuple[float, float, float, float]
    stamps: np.ndarray
    sizes: np.ndarray
    index: np.ndarray


def _match(
    where: str,
    colour: list[Ref],
    depth: list[Ref] | None,
    pose_at: Callable[[int], np.ndarray | None],
    max_dt_ns: int,
    max_skipped: float,
) -> tuple[list[tuple[Ref, Ref | None]], list[np.ndarray], list]:
    """(colour image, depth image or None) pairs and their poses, of the colour images with a
    pose (``pose_at(stamp)``) and, when depth is read, a depth image within max_dt."""
    pairs, poses, skipped = [], [], []
    d_stamps = np.array([r.stamp for r in depth or []], dtype=np.int64)
    for item in colour:
        stamp = item.stamp
        pose = pose_at(stamp)
        match = None
        if depth is not None and len(d_stamps):
            j = int(np.argmin(np.abs(d_stamps - stamp)))
            match = depth[j] if abs(int(d_stamps[j]) - stamp) <= max_dt_ns else None
        if pose is None or (depth is not None and match is None):
            skipped.append((stamp, pose is None))
            continue
        pairs.append((item, match))
        poses.append(pose)
    if skipped:
        no_pose = sum(p for _, p in skipped)
        first = skipped[0][0] / 1e9
        text = (
            f"{where}: {len(skipped)} of {len(colour)} colour images have no pose ({no_pose}) or "
            f"no depth image ({len(skipped) - no_pose}) within max_dt={max_dt_ns / 1e9:g} s; the "
            f"first at stamp {first:.9f} s"
        )
        if len(skipped) > max_skipped * len(colour) or not pairs:
            raise DatasetError(f"{text}; more than max_skipped={max_skipped:g} of them")
        log.warning("%s; skipped", text)
    return pairs, poses, skipped


def _check_frames(msgs: BagMessages, names: dict[str, str]) -> None:
    """Each ``dataset.<setting>`` frame is one tf knows."""
    frames = msgs.tf.frames()
    for name, frame in names.items():
        if frame not in frames:
            raise DatasetError(
                f"{msgs.path}: /tf and /tf_static have no frame dataset.{name}={frame!r}; "
                f"frames: {', '.join(sorted(frames)) or 'none'}"
            )
    a, b = names.values()
    if not msgs.tf.connected(a, b):
        raise DatasetError(f"{msgs.path}: tf has no chain of frames from {a!r} to {b!r}")


def pose_source(msgs: BagMessages, s: BagTopics) -> Callable[[int], np.ndarray | None]:
    """``stamp -> OpenCV camera-to-world or None`` (``BagTopics`` for the three ways):
    the pose topic's ``T_w_p(t)`` (times ``R_bo`` for body axes), or ``T_w_p(t) T_p_c(t)`` with
    ``T_p_c`` from tf when ``pose_frame`` is set, or tf's ``T_w_c(t)``."""
    max_dt_ns = int(round(s.max_dt * 1e9))
    camera = None if s.camera_frame is None else s.camera_frame.lstrip("/")
    if s.pose_topic is None:
        world = s.world_frame.lstrip("/")
        _check_frames(msgs, {"world_frame": world, "camera_frame": camera})
        return lambda t: msgs.tf.lookup(world, camera, t, max_dt_ns)
    if not msgs.poses:
        raise DatasetError(f"{msgs.path}: {s.pose_topic}: no pose messages on the topic")
    track = Track([t for t, _ in msgs.poses], [m for _, m in msgs.poses])
    if s.pose_frame is not None:
        body = s.pose_frame.lstrip("/")
        _check_frames(msgs, {"pose_frame": body, "camera_frame": camera})

        def through_tf(t: int) -> np.ndarray | None:
            pose, mount = track.at(t, max_dt_ns), msgs.tf.lookup(body, camera, t, max_dt_ns)
            return None if pose is None or mount is None else pose @ mount

        return through_tf
    axes = BODY_TO_OPTICAL if s.pose_axes == "body" else np.eye(4)

    def from_topic(t: int) -> np.ndarray | None:
        pose = track.at(t, max_dt_ns)
        return None if pose is None else pose @ axes

    return from_topic


class _Pixels:
    """The second pass's handler (``io.read_selected``): decodes, checks, undistorts and
    downscales each selected message into its frames' slots of ``images`` and ``depths``."""

    def __init__(self, n: int, calib: Calibration, s: BagTopics, d: int, where: str) -> None:
        w, h = calib.size
        self.images = np.zeros((n, h // d, w // d, 3), dtype=np.float32)
        self.depths = None if s.depth_topic is None else np.zeros(self.images.shape[:3], np.float32)
        self.filled = np.zeros((2, n), dtype=bool)
        self.calib, self.factor, self.where, self.colour_topic = calib, d, where, s.color_topic

    def _check(self, what: str, shape: tuple[int, ...]) -> None:
        w, h = self.calib.size
        if shape != (h, w):
            raise DatasetError(
                f"{self.where}: {what} image is {shape[1]}x{shape[0]}, its CameraInfo says "
                f"{w}x{h} (depth must be aligned to the colour camera, e.g. aligned_depth_to_color)"
            )

    def __call__(self, topic: str, slots: list[int], msg: object, msgtype: str) -> None:
        camera, lens, d = self.calib.camera, self.calib.lens, self.factor
        if topic == self.colour_topic:
            rgb = decode_color(msg, msgtype, f"{self.where} {msgtype.split('/')[-1]}")
            self._check("colour", rgb.shape[:2])
            image = undistort(rgb.astype(np.float32) / 255.0, camera, lens)
            self.images[slots] = area_downscale(np.ascontiguousarray(crop_to_multiple(image, d)), d)
            self.filled[0, slots] = True
        else:
            z = decode_depth(msg, msgtype, f"{self.where} depth")
            self._check("depth", z.shape)
            self.depths[slots] = downscale_nearest(undistort_depth(z, camera, lens), d)
            self.filled[1, slots] = True


def _slots(refs: list[Ref | None]) -> dict[int, list[int]]:
    """``ordinal -> frames`` it fills (one depth image may be the nearest of two frames)."""
    out: dict[int, list[int]] = {}
    for slot, ref in enumerate(refs):
        if ref is not None:
            out.setdefault(ref.ordinal, []).append(slot)
    return out


def read_bag(path: str | Path, s: BagTopics, downscale: int) -> BagFrames:
    """One bag's posed frames (module doc for the matching, decoding and downscaling), read in
    two passes: stamps, poses and calibration first, then only the pixels of the frames kept.

    Args:
        path: the bag.
        s: its topics and matching tolerances.
        downscale: d, the factor the images are shrunk by (``bag``'s module doc).

    Raises:
        DatasetError: one line naming the bag (and topic): unreadable or truncated, a missing
            topic (with the bag's topics), no CameraInfo, an unsupported encoding, images of
            another size than the CameraInfo's, too many images without a pose or depth within
            ``max_dt``, a pose that is not rigid, or every depth image all zero (frames whose
            depth is all zero are skipped with a warning, as in ``replica``).
    """
    msgs = read_messages(Path(path), s)
    where = f"{msgs.path}: {s.color_topic}"
    if not msgs.colour:
        raise DatasetError(f"{where}: no colour images on the topic")
    if msgs.info is None:
        raise DatasetError(f"{msgs.path}: {s.info_topic}: no CameraInfo message on the topic")
    calib = read_calibration(msgs.info, f"{msgs.path}: {s.info_topic}")
    if min(calib.size) < downscale:
        raise DatasetError(f"{where}: downscale {downscale} exceeds the image size {calib.size}")
    colour = sorted(msgs.colour, key=lambda r: r.stamp)
    depth = None if s.depth_topic is None else msgs.depth
    if depth is not None and not depth:
        raise DatasetError(f"{msgs.path}: {s.depth_topic}: no depth images on the topic")
    max_dt_ns = int(round(s.max_dt * 1e9))
    pairs, poses, _ = _match(where, colour, depth, pose_source(msgs, s), max_dt_ns, s.max_skipped)
    for pose, (ref, _) in zip(poses, pairs):
        check_pose(pose, msgs.path, f"pose at stamp {ref.stamp / 1e9:.9f} s")
    pixels = _Pixels(len(pairs), calib, s, downscale, where)
    wanted = {s.color_topic: _slots([c for c, _ in pairs])}
    if s.depth_topic is not None:
        wanted[s.depth_topic] = _slots([d for _, d in pairs])
    read_selected(msgs.path, wanted, pixels)
    if not pixels.filled[0].all() or (depth is not None and not pixels.filled[1].all()):
        raise DatasetError(f"{msgs.path}: the bag changed while it was read")
    keep = np.ones(len(pairs), dtype=bool)
    if pixels.depths is not None:
        keep = pixels.depths.reshape(len(pairs), -1).any(axis=1)
        if not keep.any():
            raise DatasetError(f"{msgs.path}: {s.depth_topic}: every depth image is all zero")
        if not keep.all():  # as the Replica reader does
            log.warning("%s: %d depth image(s) all zero (no measurement); frames skipped",
                        f"{msgs.path}: {s.depth_topic}", int((~keep).sum()))
    keep = slice(None) if keep.all() else keep  # a view, not a copy, when every frame stays
    k = np.array(calib.camera) / downscale
    position = {id(ref): i for i, ref in enumerate(colour)}
    return BagFrames(
        images=pixels.images[keep],
        depths=None if pixels.depths is None else pixels.depths[keep],
        poses=np.stack(poses)[keep],
        camera=(float(k[0]), float(k[1]), float(k[2]), float(k[3])),
        stamps=np.array([c.stamp for c, _ in pairs], dtype=np.int64)[keep],
        sizes=np.array([c.nbytes + (d.nbytes if d else 0) for c, d in pairs])[keep],
        index=np.array([position[id(c)] for c, _ in pairs], dtype=np.int64)[keep],
    )
