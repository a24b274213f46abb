"""What is in a bag, and the ``dataset=rosbag`` overrides that would read it (``ddnerf bag-info``).

Per topic: its type, message count, mean rate over the bag's time span ((count − 1) / span, the
rate of a topic that runs from the bag's first message to its last) and, from
its first message, the image encoding and size, the compressed format, or the frame id. The
suggestion picks the colour topic (an Image with a colour encoding or a CompressedImage,
preferring names with "color" or "rgb"), the depth topic (an Image in 16UC1 or 32FC1), the
CameraInfo nearest the colour topic (longest common name prefix), and a pose topic, else tf
between the root of the colour frame's tf chain and the colour images' ``frame_id``.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import NamedTuple

from ddnerf.data.ros.io import INFO_TYPE, TF_TOPICS, TF_TYPE, bag_kind, open_bag
from ddnerf.data.ros.messages import COLOR_ENCODINGS, DEPTH_ENCODINGS
from ddnerf.data.ros.poses import POSE_TYPES, TfTree

TF_SAMPLE = 200
"""/tf messages read to find the tf frames (every /tf_static message is read)."""


class Topic(NamedTuple):
    """One topic: name, type, message count, rate (Hz) and a note from its first message."""

    name: str
    msgtype: str
    count: int
    rate: float
    note: str
    first: object | None


class BagSummary(NamedTuple):
    """One bag: path, kind ("ROS 1", "ROS 2 sqlite3", ...), time span (ns), topics, tf frames."""

    path: Path
    kind: str
    start: int
    end: int
    topics: list[Topic]
    tf: TfTree


def _note(msg: object, msgtype: str) -> str:
    header = getattr(msg, "header", None)
    frame = f", frame {header.frame_id}" if header is not None and header.frame_id else ""
    if msgtype == "sensor_msgs/msg/Image":
        return f"{msg.encoding} {msg.width}x{msg.height}{frame}"
    if msgtype == "sensor_msgs/msg/CompressedImage":
        return f"{msg.format}{frame}"
    if msgtype == INFO_TYPE:
        return f"{msg.width}x{msg.height} {msg.distortion_model or 'no distortion'}{frame}"
    return frame.lstrip(", ")


def describe_bag(path: str | Path) -> BagSummary:
    """Topics and time span of one bag (module doc).

    Raises:
        DatasetError: the bag cannot be read.
    """
    path = Path(path)
    with open_bag(path) as reader:
        start, end = (reader.start_time, reader.end_time) if reader.message_count else (0, 0)
        span = (end - start) / 1e9
        topics, tf = [], TfTree()
        for name, info in sorted(reader.topics.items()):
            first = None
            conns = [c for c in reader.connections if c.topic == name]
            for n, (conn, _, raw) in enumerate(reader.messages(connections=conns)):
                msg = reader.deserialize(raw, conn.msgtype)
                first = msg if first is None else first
                if name in TF_TOPICS and conn.msgtype == TF_TYPE:
                    tf.add(msg, static=name == "/tf_static")
                if name not in TF_TOPICS or (name == "/tf" and n + 1 >= TF_SAMPLE):
                    break
            rate = (info.msgcount - 1) / span if span > 0 and info.msgcount > 1 else 0.0
            note = "" if first is None else _note(first, info.msgtype or "")
            topics.append(Topic(name, info.msgtype or "?", info.msgcount, rate, note, first))
    return BagSummary(path, bag_kind(path), start, end, topics, tf)


def _encoding(t: Topic) -> str:
    """The encoding of an Image topic's first message ("" for other topics)."""
    ok = t.msgtype == "sensor_msgs/msg/Image"
    return str(getattr(t.first, "encoding", "")) if ok else ""


def _colour_topic(topics: list[Topic]) -> Topic | None:
    def is_colour(t: Topic) -> bool:
        if t.msgtype == "sensor_msgs/msg/CompressedImage":
            return "depth" not in t.name.lower()
        return _encoding(t) in COLOR_ENCODINGS

    found = [t for t in topics if is_colour(t)]
    named = [t for t in found if any(k in t.name.lower() for k in ("color", "colour", "rgb"))]
    raw = [t for t in named or found if t.msgtype == "sensor_msgs/msg/Image"]
    return (raw or named or found or [None])[0]


def _common(a: str, b: str) -> int:
    return len(os.path.commonprefix([a, b]))


def suggest(summary: BagSummary) -> dict[str, str]:
    """``dataset.*`` overrides (without the prefix) that would read the bag (module doc)."""
    topics, out = summary.topics, {}
    colour = _colour_topic(topics)
    if colour is None:
        return out
    out["color_topic"] = colour.name
    infos = [t for t in topics if t.msgtype == INFO_TYPE]
    if infos:
        out["info_topic"] = max(infos, key=lambda t: _common(t.name, colour.name)).name
    depths = [t for t in topics if _encoding(t) in DEPTH_ENCODINGS]
    if depths:
        aligned = [t for t in depths if "align" in t.name]
        out["depth_topic"] = (aligned or depths)[0].name
    poses = [t for t in topics if t.msgtype in POSE_TYPES]
    frame = getattr(getattr(colour.first, "header", None), "frame_id", "").lstrip("/")
    if poses:
        out["pose_topic"] = poses[0].name
    elif frame and frame in summary.tf.frames():
        out.update(world_frame=summary.tf.chain(frame)[-1], camera_frame=frame)
    return out


def summary_lines(summary: BagSummary) -> list[str]:
    """The table of one bag's topics, for the terminal."""
    span = (summary.end - summary.start) / 1e9
    count = sum(t.count for t in summary.topics)
    lines = [
        f"{summary.path}: {summary.kind}, {count} messages, {span:.3f} s "
        f"(stamps {summary.start / 1e9:.3f} to {summary.end / 1e9:.3f})"
    ]
    width = max([5, *[len(t.name) for t in summary.topics]])
    tw = max([4, *[len(t.msgtype) for t in summary.topics]])
    lines.append(f"  {'topic':<{width}}  {'type':<{tw}}  {'count':>7}  {'Hz':>7}  first message")
    for t in summary.topics:
        row = f"  {t.name:<{width}}  {t.msgtype:<{tw}}  {t.count:>7}  {t.rate:>7.2f}  {t.note}"
        lines.append(row.rstrip())
    if summary.tf.frames():
        lines.append(f"  tf frames: {', '.join(sorted(summary.tf.frames()))}")
    return lines


def overrides_line(summaries: list[BagSummary]) -> str:
    """One command-line's worth of overrides for all the bags (those of the first bag)."""
    found = suggest(summaries[0])
    bags = ",".join(str(s.path) for s in summaries)
    parts = ["dataset=rosbag", f"dataset.bags=[{bags}]"]
    if len(summaries) > 1:
        parts.append(f"agents={len(summaries)}")
    parts += [f"dataset.{k}={v}" for k, v in found.items()]
    if "depth_topic" in found:
        parts.append("model=sdf")
    return " ".join(parts)


def missing_note(summaries: list[BagSummary]) -> list[str]:
    """What the suggestion could not find, or where the bags disagree."""
    notes, first = [], suggest(summaries[0])
    for key, what in (("color_topic", "a colour image topic"), ("info_topic", "a CameraInfo")):
        if key not in first:
            notes.append(f"note: {summaries[0].path} has no {what}")
    if "color_topic" in first and "pose_topic" not in first and "world_frame" not in first:
        notes.append(
            f"note: {summaries[0].path} has no pose topic and no tf frame of the images: set "
            "dataset.pose_topic or dataset.world_frame and dataset.camera_frame"
        )
    for s in summaries[1:]:
        if suggest(s) != first:
            notes.append(f"note: {s.path} suggests other settings: {suggest(s)}")
    return notes
