"""What a bag's frames are made of: its topics, the frames its poses are of, and how closely
messages must match in time (the part of ``bag.RosbagConfig`` that reading one bag needs).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

POSE_AXES = ("optical", "body")


@dataclass
class BagTopics:
    """Which messages of each bag make the frames (``dataset=rosbag``).

    Attributes:
        color_topic: ``sensor_msgs/Image`` (rgb8, bgr8, mono8, rgba8, bgra8) or
            ``sensor_msgs/CompressedImage`` (jpeg, png) topic, e.g. "/camera/color/image_raw".
        info_topic: ``sensor_msgs/CameraInfo`` topic of the colour camera; its first message gives
            the intrinsics, the distortion and the image size.
        depth_topic: ``sensor_msgs/Image`` depth aligned to the colour camera (16UC1 millimetres or
            32FC1 metres), e.g. "/camera/aligned_depth_to_color/image_raw"; null reads colour only
            (radiance fields; RGB-D mapping needs depth).
        pose_topic: ``geometry_msgs/PoseStamped``, ``PoseWithCovarianceStamped``,
            ``TransformStamped`` or ``nav_msgs/Odometry`` topic with the camera's pose in the world
            frame; null takes poses from /tf and /tf_static (``world_frame``, ``camera_frame``).
        pose_axes: the axes of the frame ``pose_topic`` gives the pose of: "optical" (x right,
            y down, z forward: a camera optical frame) or "body" (x forward, y left, z up: REP 103,
            e.g. a camera_link). Poses from tf are always of ``camera_frame``, read as optical.
        pose_frame: the frame ``pose_topic`` gives the pose of when it is not the camera, e.g.
            "base_link" of a robot's odometry; the camera's pose is then that pose times tf's
            transform from ``pose_frame`` to ``camera_frame`` (the camera mount, usually on
            /tf_static), and ``pose_axes`` does not apply. Null: the pose is the camera's.
        world_frame: tf: the shared world frame, e.g. "map" (every robot's must be the same).
        camera_frame: tf and ``pose_frame``: the colour camera's optical frame, e.g.
            "camera_color_optical_frame" (the colour images' ``header.frame_id``).
        max_dt: seconds; an image takes a pose (and a depth image) only from messages stamped
            within this of its own stamp. 0.05 s is half a frame at 10 Hz.
        max_skipped: fraction in [0, 1] of colour images that may lack a pose or depth within
            ``max_dt`` (skipped with a warning); more is an error.
    """

    color_topic: str = "/camera/color/image_raw"
    info_topic: str = "/camera/color/camera_info"
    depth_topic: str | None = None
    pose_topic: str | None = None
    pose_axes: str = "optical"
    pose_frame: str | None = None
    world_frame: str | None = None
    camera_frame: str | None = None
    max_dt: float = 0.05
    max_skipped: float = 0.5

    def check_topics(self) -> None:
        """Refuse a bad topic, frame or tolerance (``RosbagConfig.check`` calls it, after the
        bags)."""
        for name in ("color_topic", "info_topic"):
            if not isinstance(getattr(self, name), str) or not getattr(self, name):
                raise ValueError(f"dataset.{name}={getattr(self, name)!r} must be a topic name")
        for name in ("depth_topic", "pose_topic", "pose_frame", "world_frame", "camera_frame"):
            value = getattr(self, name)
            if value is not None and (not isinstance(value, str) or not value.strip("/")):
                raise ValueError(f"dataset.{name}={value!r} must be null or a name")
        topics = [self.color_topic, self.info_topic, self.depth_topic, self.pose_topic]
        if len({t for t in topics if t}) < sum(bool(t) for t in topics):
            raise ValueError(
                f"dataset.color_topic, info_topic, depth_topic and pose_topic must differ; got "
                f"{self.color_topic!r}, {self.info_topic!r}, {self.depth_topic!r}, "
                f"{self.pose_topic!r}"
            )
        self._check_frames()
        for name, ok, need in (
            ("max_dt", is_number(self.max_dt) and 0.0 < self.max_dt < math.inf, "a number > 0"),
            ("max_skipped", is_number(self.max_skipped) and 0.0 <= self.max_skipped <= 1.0,
             "a fraction in [0, 1]"),
        ):
            if not ok:
                raise ValueError(f"dataset.{name}={getattr(self, name)!r} must be {need}")

    def _check_frames(self) -> None:
        if self.pose_topic is None and not (self.world_frame and self.camera_frame):
            raise ValueError(
                "dataset.pose_topic is null, so poses come from /tf: set dataset.world_frame and "
                f"dataset.camera_frame (got {self.world_frame!r}, {self.camera_frame!r})"
            )
        if self.pose_frame is not None and not (self.pose_topic and self.camera_frame):
            raise ValueError(
                f"dataset.pose_frame={self.pose_frame!r} needs dataset.pose_topic and "
                f"dataset.camera_frame (got {self.pose_topic!r}, {self.camera_frame!r})"
            )
        if self.pose_topic is None and self.world_frame == self.camera_frame:
            raise ValueError(f"dataset.world_frame = dataset.camera_frame = {self.world_frame!r}")
        if self.pose_axes not in POSE_AXES:
            raise ValueError(f"dataset.pose_axes={self.pose_axes!r} must be one of {POSE_AXES}")


def is_number(value: object) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)
