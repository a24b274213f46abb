"""The generated room as robots' rosbags, written with the ``rosbags`` library's own writers:
data to try ``dataset=rosbag`` without a robot, and to test the reader against ``replica``.

# Shapes: F frames of a bag.

``write_room_bags`` writes one bag per trajectory of a room (``room.generate_room``):
``robot0.bag`` (ROS 1), ``robot1/`` (ROS 2 sqlite3), ``robot2/`` (ROS 2 MCAP), then again in
that order for more trajectories, with raw rgb8 colour, 32FC1 depth in metres, a CameraInfo
and a PoseStamped of the camera's optical frame per frame, and ``bags.json`` listing them.

``write_room_bag`` writes frames of the room into one bag as a ``BagSpec`` says: storage,
colour as raw Image (rgb8, bgr8, mono8) or CompressedImage ("jpeg": the room's own files,
"png", "jpeg90": re-encoded at quality 90), depth as 32FC1 metres or 16UC1 millimetres, poses
as PoseStamped or Odometry of the camera, as a tf chain ``map -> odom -> base_link ->
camera_color_optical_frame`` (static, dynamic, static), or ("base") as a PoseStamped of
base_link with the same static tf for the camera mount. Frame k of a bag is stamped
``T0 + k · PERIOD``; the messages' bag time is their stamp.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Writer2
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from scipy.spatial.transform import Rotation

from ddnerf.data.scenes.procedural import publish_generated
from ddnerf.data.scenes.room import read_room_scene

T0 = 1_700_000_000 * 10**9
PERIOD = 100_000_000
COLOR, DEPTH, INFO, POSE = (
    "/camera/color/image_raw",
    "/camera/depth",
    "/camera/camera_info",
    "/pose",
)
CAMERA_FRAME = "camera_color_optical_frame"
WORLD_T_ODOM = np.array(
    [[0.0, -1.0, 0.0, 0.3], [1.0, 0.0, 0.0, -0.2], [0, 0, 1, 0.1], [0, 0, 0, 1]]
)
BASE_T_CAMERA = np.array(
    [[0.0, 0.0, 1.0, 0.1], [-1.0, 0.0, 0.0, 0.0], [0, -1, 0, 0.2], [0, 0, 0, 1]]
)


STORAGES = ("ros1", "sqlite3", "mcap")


@dataclass
class BagSpec:
    """How to write one bag (module doc).

    Attributes:
        storage: "ros1", "sqlite3" or "mcap".
        image: "rgb8", "bgr8", "mono8", "jpeg", "png" or "jpeg90".
        depth: "32FC1", "16UC1" or None (no depth topic).
        pose: "pose" (PoseStamped), "odom" (Odometry), "tf" or "base".
        info: write a CameraInfo with every frame (False: the topic exists but stays empty).
    """

    storage: str = "ros1"
    image: str = "rgb8"
    depth: str | None = "32FC1"
    pose: str = "pose"
    info: bool = True


def typestore(storage: str):
    """A typestore with every type the writer needs (ROS 1's lacks tf2_msgs/TFMessage)."""
    if storage != "ros1":
        return get_typestore(Stores.ROS2_HUMBLE)
    store = get_typestore(Stores.ROS1_NOETIC)
    tf = get_types_from_msg("geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage")
    store.register(tf)
    return store


class Messages:
    """Constructors of the messages of one typestore (ROS 1 headers carry a ``seq``; ROS 1 and 2
    name CameraInfo's matrices ``K``/``k`` ...)."""

    def __init__(self, store, storage: str) -> None:
        self.store, self.ros1, self.t = store, storage == "ros1", store.types

    def header(self, stamp: int, frame: str = CAMERA_FRAME):
        kw = {"seq": 0} if self.ros1 else {}
        time = self.t["builtin_interfaces/msg/Time"](sec=stamp // 10**9, nanosec=stamp % 10**9)
        return self.t["std_msgs/msg/Header"](stamp=time, frame_id=frame, **kw)

    def image(self, stamp: int, array: np.ndarray, encoding: str):
        h, w = array.shape[:2]
        data = np.frombuffer(np.ascontiguousarray(array).tobytes(), dtype=np.uint8)
        return self.t["sensor_msgs/msg/Image"](
            header=self.header(stamp), height=h, width=w, encoding=encoding, is_bigendian=0,
            step=data.size // h, data=data,
        )

    def compressed(self, stamp: int, payload: bytes, fmt: str):
        data = np.frombuffer(payload, dtype=np.uint8)
        return self.t["sensor_msgs/msg/CompressedImage"](
            header=self.header(stamp), format=fmt, data=data
        )

    def info(self, stamp: int, cam: dict, d: tuple = (0.0,) * 5, model: str = "plumb_bob"):
        k = np.array([cam["fx"], 0, cam["cx"], 0, cam["fy"], cam["cy"], 0, 0, 1], dtype=np.float64)
        roi = self.t["sensor_msgs/msg/RegionOfInterest"](
            x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
        )
        p = np.zeros(12)
        p[[0, 2, 5, 6, 10]] = k[[0, 2, 4, 5, 8]]
        fields = dict(
            header=self.header(stamp), height=cam["h"], width=cam["w"], distortion_model=model,
            binning_x=0, binning_y=0, roi=roi,
        )
        keys = ("D", "K", "R", "P") if self.ros1 else ("d", "k", "r", "p")
        values = (np.array(d, dtype=np.float64), k, np.eye(3).reshape(-1), p)
        return self.t["sensor_msgs/msg/CameraInfo"](**fields, **dict(zip(keys, values)))

    def _pose(self, c2w: np.ndarray):
        q = Rotation.from_matrix(c2w[:3, :3]).as_quat()
        point = self.t["geometry_msgs/msg/Point"](x=c2w[0, 3], y=c2w[1, 3], z=c2w[2, 3])
        quat = self.t["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3])
        return self.t["geometry_msgs/msg/Pose"](position=point, orientation=quat)

    def pose_stamped(self, stamp: int, c2w: np.ndarray):
        pose = self._pose(c2w)
        return self.t["geometry_msgs/msg/PoseStamped"](header=self.header(stamp, "map"), pose=pose)

    def odometry(self, stamp: int, c2w: np.ndarray):
        cov = self.t["geometry_msgs/msg/PoseWithCovariance"](
            pose=self._pose(c2w), covariance=np.zeros(36)
        )
        zero = self.t["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)
        twist = self.t["geometry_msgs/msg/Twist"](linear=zero, angular=zero)
        twist = self.t["geometry_msgs/msg/TwistWithCovariance"](
            twist=twist, covariance=np.zeros(36)
        )
        return self.t["nav_msgs/msg/Odometry"](
            header=self.header(stamp, "map"), child_frame_id=CAMERA_FRAME, pose=cov, twist=twist
        )

    def tf(self, stamp: int, parent: str, child: str, t: np.ndarray):
        q = Rotation.from_matrix(t[:3, :3]).as_quat()
        vec = self.t["geometry_msgs/msg/Vector3"](x=t[0, 3], y=t[1, 3], z=t[2, 3])
        quat = self.t["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3])
        tr = self.t["geometry_msgs/msg/Transform"](translation=vec, rotation=quat)
        stamped = self.t["geometry_msgs/msg/TransformStamped"](
            header=self.header(stamp, parent), child_frame_id=child, transform=tr
        )
        return self.t["tf2_msgs/msg/TFMessage"](transforms=[stamped])


class BagWriter:
    """A new bag of one storage at ``path``, open for ``write(topic, type, stamp, message)``;
    ``close()`` finishes it."""

    def __init__(self, path: Path, storage: str) -> None:
        self.store = typestore(storage)
        self.ros1 = storage == "ros1"
        if self.ros1:
            self.writer = Writer1(path)
        else:
            plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
            self.writer = Writer2(path, version=9, storage_plugin=plugin)
        self.writer.open()
        self.conns: dict[str, object] = {}
        self.msgs = Messages(self.store, storage)

    def connect(self, topic: str, msgtype: str) -> None:
        if topic not in self.conns:
            self.conns[topic] = self.writer.add_connection(topic, msgtype, typestore=self.store)

    def write(self, topic: str, msgtype: str, stamp: int, msg: object) -> None:
        self.connect(topic, msgtype)
        ser = self.store.serialize_ros1 if self.ros1 else self.store.serialize_cdr
        self.writer.write(self.conns[topic], stamp, ser(msg, msgtype))

    def close(self) -> None:
        self.writer.close()


def room_camera(room: Path) -> dict:
    """The room's ``cam_params.json`` camera (w, h, fx, fy, cx, cy, scale)."""
    return json.loads((room / "cam_params.json").read_text())["camera"]


def room_trajectory(room: Path) -> np.ndarray:
    """OpenCV camera-to-world float64 [N, 4, 4] of traj.txt."""
    return np.loadtxt(room / "traj.txt").reshape(-1, 4, 4)


def colour_message(m: Messages, stamp: int, room: Path, i: int, image: str):
    """(type, message) of frame i's colour image in the requested form."""
    path = room / "results" / f"frame{i:06d}.jpg"
    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image in ("rgb8", "bgr8", "mono8"):
        array = {"rgb8": bgr[..., ::-1], "bgr8": bgr, "mono8": bgr[..., 1]}[image]
        return "sensor_msgs/msg/Image", m.image(stamp, array, image)
    if image == "jpeg":
        payload, fmt = path.read_bytes(), "jpeg"
    else:
        ext, flags = (".png", []) if image == "png" else (".jpg", [cv2.IMWRITE_JPEG_QUALITY, 90])
        payload, fmt = cv2.imencode(ext, bgr, flags)[1].tobytes(), ext[1:]
    return "sensor_msgs/msg/CompressedImage", m.compressed(stamp, payload, fmt)


def depth_message(m: Messages, stamp: int, room: Path, i: int, kind: str, scale: float):
    """Frame i's depth PNG as a 32FC1 (metres) or 16UC1 (millimetres) Image."""
    units = cv2.imread(str(room / "results" / f"depth{i:06d}.png"), cv2.IMREAD_UNCHANGED)
    metres = units.astype(np.float64) / scale
    if kind == "32FC1":
        return m.image(stamp, metres.astype(np.float32), "32FC1")
    return m.image(stamp, np.round(metres * 1000.0).astype(np.uint16), "16UC1")


def write_pose(w: BagWriter, spec: BagSpec, stamp: int, c2w: np.ndarray) -> None:
    """The pose of OpenCV camera-to-world ``c2w`` in the form ``spec.pose`` asks for."""
    if spec.pose in ("pose", "base"):
        pose = c2w @ np.linalg.inv(BASE_T_CAMERA) if spec.pose == "base" else c2w
        w.write(POSE, "geometry_msgs/msg/PoseStamped", stamp, w.msgs.pose_stamped(stamp, pose))
    elif spec.pose == "odom":
        w.write(POSE, "nav_msgs/msg/Odometry", stamp, w.msgs.odometry(stamp, c2w))
    else:
        odom_t_base = np.linalg.solve(WORLD_T_ODOM, c2w) @ np.linalg.inv(BASE_T_CAMERA)
        msg = w.msgs.tf(stamp, "odom", "base_link", odom_t_base)
        w.write("/tf", "tf2_msgs/msg/TFMessage", stamp, msg)


def write_room_bag(path: Path, room: Path, frames: range | list, spec: BagSpec) -> Path:
    """Frames ``frames`` of the room as one bag at ``path`` (module doc); returns ``path``."""
    w = BagWriter(path, spec.storage)
    cam, c2w = room_camera(room), room_trajectory(room)
    if spec.pose in ("tf", "base"):
        for parent, child, t in (
            ("map", "odom", WORLD_T_ODOM),
            ("base_link", CAMERA_FRAME, BASE_T_CAMERA),
        ):
            w.write("/tf_static", "tf2_msgs/msg/TFMessage", T0, w.msgs.tf(T0, parent, child, t))
    w.connect(INFO, "sensor_msgs/msg/CameraInfo")
    for k, i in enumerate(frames):
        stamp = T0 + k * PERIOD
        if spec.info:
            w.write(INFO, "sensor_msgs/msg/CameraInfo", stamp, w.msgs.info(stamp, cam))
        write_pose(w, spec, stamp, c2w[i])
        msgtype, msg = colour_message(w.msgs, stamp, room, i, spec.image)
        w.write(COLOR, msgtype, stamp, msg)
        if spec.depth is not None:
            depth = depth_message(w.msgs, stamp, room, i, spec.depth, cam["scale"])
            w.write(DEPTH, "sensor_msgs/msg/Image", stamp, depth)
    w.close()
    return path


def _write_bags(folder: Path, params: dict) -> None:
    room = Path(params["room"])
    ranges = read_room_scene(room)["trajectories"]
    names = []
    for a, (start, end) in enumerate(ranges):
        storage = STORAGES[a % len(STORAGES)]
        name = f"robot{a}.bag" if storage == "ros1" else f"robot{a}"
        write_room_bag(folder / name, room, range(start, end), BagSpec(storage))
        names.append(name)
    manifest = {"format_version": 1, "params": params, "bags": names}
    (folder / "bags.json").write_text(json.dumps(manifest, indent=1))


def _has_bags(out: Path, params: dict) -> bool:
    try:
        manifest = json.loads((out / "bags.json").read_text())
    except (OSError, ValueError):
        return False
    return isinstance(manifest, dict) and manifest.get("params") == params


def write_room_bags(room: str | Path, out: str | Path) -> list[Path]:
    """One bag per trajectory of the generated room at ``room`` into the folder ``out`` (module
    doc); written into a temporary sibling and renamed when complete, reused if already there.

    Returns:
        The bags in trajectory order: ``dataset.bags`` for one agent per trajectory.

    Raises:
        DatasetError: ``room`` is not a generated room, or ``out`` holds something else.
    """
    params = {"room": str(Path(room).resolve())}
    out = publish_generated(Path(out), params, _has_bags, _write_bags, "the room's bags")
    names = json.loads((out / "bags.json").read_text())["bags"]
    return [out / n for n in names]
