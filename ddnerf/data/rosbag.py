"""Reader for robots' rosbags: ROS 1 ``.bag`` files, ROS 2 folders (sqlite3 or MCAP) and bare
``.mcap`` / ``.db3`` files, read with the pure-Python ``rosbags`` library (no ROS install).

# Shapes: N frames, H image height, W image width, d downscale factor, B bags.

From each bag: colour images (``color_topic``), optionally aligned depth images
(``depth_topic``, the colour camera's pixels), the first CameraInfo of ``info_topic``, and
poses from ``pose_topic`` or from ``/tf`` + ``/tf_static`` (``T_world_camera``). Message
decoding and the axis conventions are in ``ros_messages``.

Frames: every colour image, in the order of its header stamp (the time the picture was taken;
the bag's receive time when the stamp is 0), gets the pose at its stamp (``ros_messages.Track``:
interpolated between the samples around it, or the nearest, within ``max_dt``) and the depth
image with the nearest stamp within ``max_dt``. Images without either are counted and skipped
(a warning names the count and the first stamp; more than ``max_skipped`` of them is an
error). Each image is undistorted into the pinhole camera of its CameraInfo
(``lens.undistort``; depth by nearest neighbour), then shrunk by d as in ``replica``: cropped to
a multiple of d, colour averaged over d x d blocks, depth of the pixel nearest each block's
centre, intrinsics ``(f_x, f_y, c_x + ½, c_y + ½) / d``.

Several bags: bag b's frames follow bag b − 1's. Frames 0, k, 2k, ... of that whole sequence
(k = ``hold_every``) are the test split, as ``replica`` does for one sequence, and
``BagScene.segments[b]`` is bag b's [start, end) range of the training split: agent b reads bag
b (``bag_parts``). All bags' poses must be in one shared world frame.
"""

from __future__ import annotations

import logging
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

import numpy as np

from ddnerf.data.blender import area_downscale
from ddnerf.data.lens import undistort
from ddnerf.data.partition import hold_out
from ddnerf.data.replica import check_pose, crop_to_multiple, downscale_nearest
from ddnerf.data.ros_messages import (
    BODY_TO_OPTICAL,
    OPTICAL_TO_BLENDER,
    Calibration,
    Track,
    decode_color,
    decode_depth,
    read_calibration,
    undistort_depth,
)
from ddnerf.data.rosbag_io import BagMessages, read_messages
from ddnerf.data.views import DatasetError, Views

log = logging.getLogger("ddnerf")

POSE_AXES = ("optical", "body")


@dataclass
class RosbagSettings:
    """What to read from the bags (``dataset=rosbag``).

    Attributes:
        bags: one entry per robot: a ROS 1 ``.bag`` file, a ROS 2 bag folder (with
            ``metadata.yaml``, sqlite3 or MCAP storage) or a bare ``.mcap`` / ``.db3`` file.
            With several, agent i reads entry i (their number must equal the agents); a single
            bag is split among the agents by ``dataset.partition``.
        color_topic: ``sensor_msgs/Image`` (rgb8, bgr8, mono8, rgba8, bgra8) or
            ``sensor_msgs/CompressedImage`` (jpeg, png) topic, e.g. "/camera/color/image_raw".
        info_topic: ``sensor_msgs/CameraInfo`` topic of the colour camera; its first message gives
            the intrinsics, the distortion and the image size.
        depth_topic: ``sensor_msgs/Image`` depth aligned to the colour camera (16UC1 millimetres or
            32FC1 metres), e.g. "/camera/aligned_depth_to_color/image_raw"; None reads colour only
            (radiance fields; RGB-D mapping needs depth).
        pose_topic: ``geometry_msgs/PoseStamped``, ``PoseWithCovarianceStamped``,
            ``TransformStamped`` or ``nav_msgs/Odometry`` topic with the camera's pose in the world
            frame; None takes poses from /tf and /tf_static (``world_frame``, ``camera_frame``).
        pose_axes: the axes of the frame ``pose_topic`` gives the pose of: "optical" (x right,
            y down, z forward: a camera optical frame) or "body" (x forward, y left, z up: REP 103,
            e.g. a camera_link). Poses from tf are always of ``camera_frame``, read as optical.
        world_frame: tf: the shared world frame, e.g. "map" (every robot's must be the same).
        camera_frame: tf: the colour camera's optical frame, e.g. "camera_color_optical_frame"
            (the colour images' ``header.frame_id``).
        max_dt: seconds; an image takes a pose (and a depth image) only from messages stamped
            within this of its own stamp. 0.05 s is half a frame at 10 Hz.
        max_skipped: fraction in [0, 1] of colour images that may lack a pose or depth within
            ``max_dt`` (skipped with a warning); more is an error.
        downscale: integer factor d >= 1 (module doc).
        hold_every: k >= 2: frames 0, k, 2k, ... of all bags' frames are the test split.
        near: near bound of ray sampling, metres (> 0).
        far: far bound of ray sampling, metres (> near, finite).
    """

    bags: list[str] = field(default_factory=list)
    color_topic: str = "/camera/color/image_raw"
    info_topic: str = "/camera/color/camera_info"
    depth_topic: str | None = None
    pose_topic: str | None = None
    pose_axes: str = "optical"
    world_frame: str | None = None
    camera_frame: str | None = None
    max_dt: float = 0.05
    max_skipped: float = 0.5
    downscale: int = 1
    hold_every: int = 8
    near: float = 0.05
    far: float = 12.0

    def __post_init__(self) -> None:
        if isinstance(self.bags, str) or not self.bags:
            raise ValueError(f"dataset.bags={self.bags!r} must be a non-empty list of bag paths")
        self.bags = [str(b) for b in self.bags]
        for name in ("color_topic", "info_topic"):
            if not isinstance(getattr(self, name), str) or not getattr(self, name):
                raise ValueError(f"dataset.{name}={getattr(self, name)!r} must be a topic name")
        if self.pose_topic is None and not (self.world_frame and self.camera_frame):
            raise ValueError(
                "dataset.pose_topic is null, so poses come from /tf: set dataset.world_frame and "
                f"dataset.camera_frame (got {self.world_frame!r}, {self.camera_frame!r})"
            )
        if self.pose_topic is None and self.world_frame == self.camera_frame:
            raise ValueError(f"dataset.world_frame = dataset.camera_frame = {self.world_frame!r}")
        if self.pose_axes not in POSE_AXES:
            raise ValueError(f"dataset.pose_axes={self.pose_axes!r} must be one of {POSE_AXES}")
        for name, ok, need in (
            ("max_dt", _number(self.max_dt) and 0.0 < self.max_dt < math.inf, "a number > 0"),
            ("max_skipped", _number(self.max_skipped) and 0.0 <= self.max_skipped <= 1.0,
             "a fraction in [0, 1]"),
            ("downscale", _integer(self.downscale) and self.downscale >= 1, "an integer >= 1"),
            ("hold_every", _integer(self.hold_every) and self.hold_every >= 2, "an integer >= 2"),
        ):  # fmt: skip
            if not ok:
                raise ValueError(f"dataset.{name}={getattr(self, name)!r} must be {need}")
        if not (_number(self.near) and _number(self.far) and 0.0 < self.near < self.far < math.inf):
            raise ValueError(
                f"dataset.near={self.near!r}, dataset.far={self.far!r}: need 0 < near < far < inf"
            )


def _number(value: object) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _integer(value: object) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


class BagFrames(NamedTuple):
    """One bag's frames after matching and decoding, in stamp order: images float32 [N, H, W, 3],
    depths float32 [N, H, W] or None, OpenCV camera-to-world float64 [N, 4, 4], intrinsics
    (f_x, f_y, c_x, c_y) of the downscaled images, stamps int64 [N] ns, message bytes [N]."""

    images: np.ndarray
    depths: np.ndarray | None
    poses: np.ndarray
    camera: tuple[float, float, float, float]
    stamps: np.ndarray
    sizes: np.ndarray


class BagScene(NamedTuple):
    """All bags' frames: (train, test) views, ``segments[b]`` = bag b's [start, end) range in
    train, and ``stamps`` float64 [N_train] seconds since each frame's bag's first frame (the
    bag's own rhythm, for streaming frames online)."""

    train: Views
    test: Views
    segments: list[tuple[int, int]]
    stamps: np.ndarray


def _match(
    where: str, colour: list, depth: list | None, pose_at, max_dt_ns: int, max_skipped: float
) -> tuple[list[tuple], list[np.ndarray], list]:
    """(colour message, depth message or None) pairs and their poses, of the colour messages
    with a pose (``pose_at(stamp)``) and, when depth is read, a depth image within max_dt."""
    pairs, poses, skipped = [], [], []
    d_stamps = np.array([s for s, *_ in depth or []], dtype=np.int64)
    for item in colour:
        stamp = item[0]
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


def _pose_source(msgs: BagMessages, s: RosbagSettings):
    """``stamp -> OpenCV camera-to-world or None`` of the bag's pose topic or tf."""
    max_dt_ns = int(round(s.max_dt * 1e9))
    if s.pose_topic is not None:
        track = Track([t for t, _ in msgs.poses], [m for _, m in msgs.poses])
        axes = BODY_TO_OPTICAL if s.pose_axes == "body" else np.eye(4)

        def from_topic(t: int) -> np.ndarray | None:
            pose = track.at(t, max_dt_ns)
            return None if pose is None else pose @ axes

        return from_topic
    world, camera = s.world_frame.lstrip("/"), s.camera_frame.lstrip("/")
    frames = msgs.tf.frames()
    for name, frame in (("world_frame", world), ("camera_frame", camera)):
        if frame not in frames:
            raise DatasetError(
                f"{msgs.path}: /tf and /tf_static have no frame dataset.{name}={frame!r}; "
                f"frames: {', '.join(sorted(frames)) or 'none'}"
            )
    if not msgs.tf.connected(world, camera):
        raise DatasetError(f"{msgs.path}: tf has no chain of frames from {world!r} to {camera!r}")
    return lambda t: msgs.tf.lookup(world, camera, t, max_dt_ns)


def _decode_frame(pair: tuple, calib: Calibration, factor: int, where: str) -> tuple:
    """(image float32 [H/d, W/d, 3], depth float32 [H/d, W/d] or None, message bytes)."""
    (_, msg, msgtype, nbytes), depth = pair
    rgb = decode_color(msg, msgtype, f"{where} {msgtype.split('/')[-1]}")
    z = None if depth is None else decode_depth(depth[1], depth[2], f"{where} depth")
    w, h = calib.size
    for what, shape in (("colour", rgb.shape[:2]), ("depth", None if z is None else z.shape)):
        if shape is not None and shape != (h, w):
            raise DatasetError(
                f"{where}: {what} image is {shape[1]}x{shape[0]}, its CameraInfo says {w}x{h}"
            )
    image = undistort(rgb.astype(np.float32) / 255.0, calib.camera, calib.lens)
    image = area_downscale(np.ascontiguousarray(crop_to_multiple(image, factor)), factor)
    if z is not None:
        z = downscale_nearest(undistort_depth(z, calib.camera, calib.lens), factor)
    return image, z, nbytes + (0 if depth is None else depth[3])


def read_bag(path: str | Path, s: RosbagSettings) -> BagFrames:
    """One bag's posed frames (module doc for the matching, decoding and downscaling).

    Raises:
        DatasetError: one line naming the bag (and topic): unreadable or truncated, a missing
            topic (with the bag's topics), no CameraInfo, an unsupported encoding, images of
            another size than the CameraInfo's, too many images without a pose or depth within
            ``max_dt``, or a pose that is not rigid.
    """
    msgs = read_messages(Path(path), s)
    where = f"{msgs.path}: {s.color_topic}"
    if not msgs.colour:
        raise DatasetError(f"{where}: no colour images on the topic")
    if msgs.info is None:
        raise DatasetError(f"{msgs.path}: {s.info_topic}: no CameraInfo message on the topic")
    calib = read_calibration(msgs.info, f"{msgs.path}: {s.info_topic}")
    if min(calib.size) < s.downscale:
        raise DatasetError(f"{where}: downscale {s.downscale} exceeds the image size {calib.size}")
    colour = sorted(msgs.colour, key=lambda m: m[0])
    depth = None if s.depth_topic is None else msgs.depth
    if depth is not None and not depth:
        raise DatasetError(f"{msgs.path}: {s.depth_topic}: no depth images on the topic")
    max_dt_ns = int(round(s.max_dt * 1e9))
    pairs, poses, _ = _match(where, colour, depth, _pose_source(msgs, s), max_dt_ns, s.max_skipped)
    for pose, (item, _) in zip(poses, pairs):
        check_pose(pose, msgs.path, f"pose at stamp {item[0] / 1e9:.9f} s")
    frames = [_decode_frame(p, calib, s.downscale, where) for p in pairs]
    k = np.array(calib.camera) / s.downscale
    return BagFrames(
        images=np.stack([f[0] for f in frames]),
        depths=None if depth is None else np.stack([f[1] for f in frames]),
        poses=np.stack(poses),
        camera=(float(k[0]), float(k[1]), float(k[2]), float(k[3])),
        stamps=np.array([item[0] for item, _ in pairs], dtype=np.int64),
        sizes=np.array([f[2] for f in frames], dtype=np.int64),
    )


def frame_names(bags: list[str], counts: list[int]) -> list[str]:
    """``<bag stem>_<frame index>`` per frame, file-name safe; bags whose stems collide are told
    apart by their position, ``<b>_<stem>_<i>``."""
    stems = [re.sub(r"[^A-Za-z0-9_.-]+", "_", Path(b.rstrip("/")).stem) or "bag" for b in bags]
    if len(set(stems)) < len(stems):
        stems = [f"{b}_{stem}" for b, stem in enumerate(stems)]
    return [f"{stem}_{i:06d}" for stem, n in zip(stems, counts) for i in range(n)]


def _views(idx: np.ndarray, bags: list[BagFrames], names: list[str], s: RosbagSettings) -> Views:
    """Frames ``idx`` of the concatenated bags as Views with Blender poses."""
    cat = {
        key: np.concatenate([getattr(b, key) for b in bags])[idx]
        for key in ("images", "poses", "sizes")
    }
    k = np.concatenate([np.tile(np.float32(b.camera), (len(b.stamps), 1)) for b in bags])[idx]
    depths = None
    if bags[0].depths is not None:
        depths = np.concatenate([b.depths for b in bags])[idx]
    height, width = bags[0].images.shape[1:3]
    return Views(
        images=cat["images"],
        poses=(cat["poses"] @ OPTICAL_TO_BLENDER).astype(np.float32),
        focal=float(k[0, 0]) if len(k) else float(bags[0].camera[0]),
        height=height,
        width=width,
        near=float(s.near),
        far=float(s.far),
        names=[names[i] for i in idx],
        depths=depths,
        file_bytes=cat["sizes"],
        intrinsics=k,
    )


def read_bags(s: RosbagSettings) -> BagScene:
    """Every bag of ``s.bags`` as (train, test) views with each bag's segment (module doc).

    Raises:
        DatasetError: as ``read_bag``; bags whose images differ in size; too few frames for a
            training view.
    """
    bags = [read_bag(b, s) for b in s.bags]
    shapes = {b.images.shape[1:3] for b in bags}
    if len(shapes) > 1:
        sizes = ", ".join(
            f"{p}: {b.images.shape[2]}x{b.images.shape[1]}" for p, b in zip(s.bags, bags)
        )
        raise DatasetError(f"dataset.bags: the downscaled images differ in size ({sizes})")
    counts = [len(b.stamps) for b in bags]
    train, test = hold_out(sum(counts), s.hold_every)
    if len(train) == 0:
        raise DatasetError(
            f"{s.bags[0]}: {sum(counts)} frame(s) leave no training view with "
            f"hold_every={s.hold_every}"
        )
    names = frame_names(s.bags, counts)
    starts = np.cumsum([0, *counts])
    segments = [
        (int(np.searchsorted(train, a)), int(np.searchsorted(train, b)))
        for a, b in zip(starts[:-1], starts[1:])
    ]
    rel = np.concatenate([(b.stamps - b.stamps[0]) / 1e9 for b in bags])[train]
    return BagScene(_views(train, bags, names, s), _views(test, bags, names, s), segments, rel)


def load_rosbag(s: RosbagSettings) -> tuple[Views, Views]:
    """(train, test) of ``read_bags``, the form every dataset reader returns."""
    scene = read_bags(s)
    return scene.train, scene.test


def check_agents(s: RosbagSettings, agents: int) -> None:
    """Several bags need exactly one agent per bag; one bag fits any number of agents.

    Raises:
        DatasetError: ``agents`` differs from the number of bags (two or more).
    """
    if len(s.bags) > 1 and agents != len(s.bags):
        raise DatasetError(
            f"dataset.bags has {len(s.bags)} bags (one per agent) but agents={agents}; set "
            f"agents={len(s.bags)} or give one bag per agent"
        )


def bag_parts(segments: list[tuple[int, int]]) -> list[np.ndarray]:
    """Training-view indices per agent, agent b owning bag b's segment: the partition to use in
    place of ``partition_views`` when several bags are read.

    Raises:
        DatasetError: a bag left no training view.
    """
    for b, (start, end) in enumerate(segments):
        if end <= start:
            raise DatasetError(f"dataset.bags[{b}]: no training frame (all held out or skipped)")
    return [np.arange(a, b, dtype=np.int64) for a, b in segments]
