"""Opening a bag with ``rosbags``, and the reader's two passes over it: ``read_messages`` collects
the CameraInfo, the poses and each image's stamp, ``read_selected`` then decodes only the images
of the frames kept.

Every failure of the library on a bad file (not a bag, truncated, a message that does not
deserialise) becomes one ``DatasetError`` line naming the bag.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, NamedTuple

from ddnerf.data.ros.messages import stamp_ns
from ddnerf.data.ros.poses import POSE_TYPES, TfTree, pose_message
from ddnerf.data.ros.topics import BagTopics
from ddnerf.data.views import DatasetError

if TYPE_CHECKING:
    from rosbags.highlevel import AnyReader


IMAGE_TYPES = ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage")
INFO_TYPE = "sensor_msgs/msg/CameraInfo"
TF_TYPE = "tf2_msgs/msg/TFMessage"
TF_TOPICS = ("/tf", "/tf_static")


def _import_reader() -> type:
    try:
        from rosbags.highlevel import AnyReader
    except ImportError:  # pragma: no cover - rosbags is a required dependency
        raise DatasetError(
            "dataset=rosbag needs the package rosbags (pip install rosbags)"
        ) from None
    return AnyReader


def bag_kind(path: Path) -> str:
    """The storage: "ROS 1", "ROS 2 sqlite3", "ROS 2 MCAP", or "ROS 2" for a folder of neither."""
    if path.suffix == ".bag":
        return "ROS 1"
    files = [path] if path.is_file() else list(path.iterdir())
    for suffix, name in ((".mcap", "ROS 2 MCAP"), (".db3", "ROS 2 sqlite3")):
        if any(f.suffix == suffix for f in files):
            return name
    return "ROS 2"


@contextmanager
def open_bag(path: Path) -> Iterator[AnyReader]:
    """An open ``AnyReader`` of one bag; the library's errors become one DatasetError line."""
    if not path.exists():
        raise DatasetError(f"{path}: bag does not exist")
    if path.is_dir() and not (path / "metadata.yaml").is_file():
        raise DatasetError(f"{path}: folder has no metadata.yaml (not a ROS 2 bag)")
    if path.is_file() and path.suffix not in (".bag", ".mcap", ".db3"):
        raise DatasetError(f"{path}: not a bag (.bag, .mcap, .db3 or a ROS 2 bag folder)")
    from rosbags.typesys import Stores, get_typestore

    reader = _import_reader()([path], default_typestore=get_typestore(Stores.LATEST))
    try:
        reader.open()
    except DatasetError:
        raise
    except Exception as err:  # the library raises many kinds on a corrupt file
        raise DatasetError(
            f"{path}: cannot be read as a {bag_kind(path)} bag ({_why(err)})"
        ) from None
    try:
        yield reader
    except DatasetError:
        raise
    except Exception as err:
        raise DatasetError(f"{path}: is truncated or corrupt ({_why(err)})") from None
    finally:
        reader.close()


def _why(err: Exception) -> str:
    text = " ".join(str(err).split())[:200]
    return f"{type(err).__name__}: {text}" if text else type(err).__name__


class Ref(NamedTuple):
    """An image message found in the first pass: stamp (ns), position among the topic's
    messages in bag order, message type, serialised size in bytes."""

    stamp: int
    ordinal: int
    msgtype: str
    nbytes: int


class BagMessages(NamedTuple):
    """The messages of one bag the reader uses.

    Attributes:
        path: the bag.
        colour: ``Ref`` per colour image, in bag order; the stamp is the header's, or the bag's
            receive time when the header's is 0. Pixels are read later (``read_selected``).
        depth: the same per depth image (empty without a depth topic).
        info: the first CameraInfo, or None.
        poses: (stamp ns, float64 [4, 4]) per pose message (pose topic only).
        tf: /tf and /tf_static (read for tf poses and ``pose_frame`` only).
    """

    path: Path
    colour: list
    depth: list
    info: object | None
    poses: list
    tf: TfTree


def _require_topics(path: Path, reader: AnyReader, wanted: dict[str, tuple[str, ...]]) -> None:
    """Each wanted topic is in the bag with one of its accepted types."""
    topics = {c.topic: c.msgtype for c in reader.connections}
    listed = ", ".join(f"{t} ({m})" for t, m in sorted(topics.items())) or "none"
    for topic, types in wanted.items():
        if topic not in topics:
            raise DatasetError(f"{path}: no topic {topic}; the bag has: {listed}")
        if topics[topic] not in types:
            short = ", ".join(t.replace("/msg/", "/") for t in types)
            raise DatasetError(f"{path}: topic {topic} is {topics[topic]}, expected {short}")


def _wanted(s: BagTopics) -> dict[str, tuple[str, ...]]:
    wanted = {s.color_topic: IMAGE_TYPES, s.info_topic: (INFO_TYPE,)}
    if s.depth_topic is not None:
        wanted[s.depth_topic] = IMAGE_TYPES
    if s.pose_topic is not None:
        wanted[s.pose_topic] = POSE_TYPES
    return wanted


def _add_pose(out: BagMessages, topic: str, msgtype: str, msg: object) -> None:
    """A pose message into ``out.poses``, or a TFMessage into ``out.tf``.

    Raises:
        DatasetError: naming the bag, topic and stamp, for a zero or non-finite quaternion or a
            non-finite translation.
    """
    try:
        if topic in TF_TOPICS:
            out.tf.add(msg, static=topic == "/tf_static")
        else:
            out.poses.append(pose_message(msg, msgtype))
    except ValueError as err:
        stamp = stamp_ns(msg.transforms[0].header if topic in TF_TOPICS else msg.header)
        raise DatasetError(f"{out.path}: {topic}: at stamp {stamp / 1e9:.9f} s: {err}") from None


def read_messages(path: Path, s: BagTopics) -> BagMessages:
    """First pass: the topics of ``s`` in the bag's time order (images as ``Ref``, no pixels).

    Raises:
        DatasetError: the bag cannot be read, a topic is missing or of the wrong type, or poses
            come from tf and the bag has neither /tf nor /tf_static.
    """
    out = BagMessages(path, [], [], None, [], TfTree())
    info = None
    with open_bag(path) as reader:
        wanted = _wanted(s)
        _require_topics(path, reader, wanted)
        topics = set(wanted)
        if s.pose_topic is None or s.pose_frame is not None:
            present = {c.topic for c in reader.connections} & set(TF_TOPICS)
            if not present:
                _require_topics(path, reader, {"/tf": (TF_TYPE,)})
            topics |= present
        conns = [c for c in reader.connections if c.topic in topics]
        for conn, bag_time, raw in reader.messages(connections=conns):
            if conn.topic == s.info_topic:
                if info is None:
                    info = reader.deserialize(raw, conn.msgtype)
                continue
            msg = reader.deserialize(raw, conn.msgtype)
            if conn.topic in TF_TOPICS or conn.topic == s.pose_topic:
                _add_pose(out, conn.topic, conn.msgtype, msg)
            else:
                refs = out.colour if conn.topic == s.color_topic else out.depth
                stamp = stamp_ns(msg.header) or int(bag_time)
                refs.append(Ref(stamp, len(refs), conn.msgtype, len(raw)))
    return out._replace(info=info)


def read_selected(
    path: Path, wanted: dict[str, dict[int, list[int]]], handle: Callable[..., None]
) -> None:
    """Second pass: ``handle(topic, slots, message, type)`` for each image message whose
    ordinal (``Ref.ordinal``) is a key of ``wanted[topic]``, its value the slots it fills; one
    message is deserialised at a time, so a bag's pixels are never all in memory at once.
    """
    with open_bag(path) as reader:
        conns = [c for c in reader.connections if c.topic in wanted]
        seen = dict.fromkeys(wanted, 0)
        for conn, _, raw in reader.messages(connections=conns):
            ordinal, seen[conn.topic] = seen[conn.topic], seen[conn.topic] + 1
            slots = wanted[conn.topic].get(ordinal)
            if slots:
                handle(conn.topic, slots, reader.deserialize(raw, conn.msgtype), conn.msgtype)
