"""Reader for robots' rosbags: ROS 1 ``.bag`` files, ROS 2 folders (sqlite3 or MCAP) and bare
``.mcap`` / ``.db3`` files, read with the pure-Python ``rosbags`` library (no ROS install).

# Shapes: N frames, H image height, W image width, d downscale factor, B bags.

From each bag: colour images (``color_topic``), optionally aligned depth images
(``depth_topic``, the colour camera's pixels), the first CameraInfo of ``info_topic``, and
poses from ``pose_topic`` or from ``/tf`` + ``/tf_static`` (``T_world_camera``). Message
decoding is in ``messages``, poses and the axis conventions in ``poses``, the steps
below for one bag in ``frames``.

Frames: every colour image, in the order of its header stamp (the time the picture was taken;
the bag's receive time when the stamp is 0), gets the pose at its stamp (``poses.Track``:
interpolated between the samples around it, or the nearest, within ``max_dt``) and the depth
image with the nearest stamp within ``max_dt``. Images without either are counted and skipped
(a warning names the count and the first stamp; more than ``max_skipped`` of them is an
error), and so, as in ``replica``, are frames whose depth image is all zero. Each image is
undistorted into the pinhole camera of its CameraInfo (``lens.undistort``; depth by nearest
neighbour), then shrunk by d as in ``replica``: cropped to a multiple of d, colour averaged over
d x d blocks, depth of the pixel nearest each block's centre, intrinsics
``(f_x, f_y, c_x + ½, c_y + ½) / d``.

Several bags: bag b's frames follow bag b − 1's. Frames 0, k, 2k, ... of that whole sequence
(k = ``hold_every``) are the test split, as ``replica`` does for one sequence, and
``BagScene.segments[b]`` is bag b's [start, end) range of the training split: agent b reads bag
b (``bag_parts``). All bags' poses must be in one shared world frame. With ``trajectories`` set,
each trajectory holds out its own frames 0, k, 2k, ... instead
(``partition.hold_out_by_trajectory``): each bag is one, or one bag is T of equal length one
after another, as ``replica`` splits a sequence.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import ClassVar, NamedTuple

import numpy as np

from ddnerf.data.config import DatasetConfig, HoldOut, NearFar, is_int
from ddnerf.data.partition import hold_out, hold_out_by_trajectory, trajectory_labels
from ddnerf.data.ros.frames import BagFrames, read_bag
from ddnerf.data.ros.poses import OPTICAL_TO_BLENDER
from ddnerf.data.ros.topics import BagTopics, is_number
from ddnerf.data.views import DatasetError, Views


@dataclass
class RosbagConfig(DatasetConfig, NearFar, HoldOut, BagTopics):
    """One rosbag per robot, or one bag for the whole team (``dataset=rosbag``, read with the
    ``rosbags`` library: no ROS install). The topics and how they are matched are
    ``topics.BagTopics``' settings; "downscale" is the factor d of the module doc, frames 0, k,
    2k, ... (k = ``hold_every``) of all bags' frames are the test split, and ``near``/``far``
    are metres.

    Attributes:
        bags: one entry per robot: a ROS 1 ``.bag`` file, a ROS 2 bag folder (with
            ``metadata.yaml``, sqlite3 or MCAP storage) or a bare ``.mcap`` / ``.db3`` file.
            With several, agent i reads entry i (their number must equal the agents); a single
            bag is split among the agents by ``dataset.partition``.
        gt_mesh: ground-truth mesh (PLY/OBJ) for the mesh metrics of RGB-D mapping.
        trajectories: null holds out frames 0, k, 2k, ... of all bags' frames in order; T makes
            each robot's trajectory hold out its own frames, so every robot keeps exactly its
            trajectory's training frames: with several bags T is their number (each bag one
            trajectory), one bag is T trajectories of equal length one after another.
    """

    NEEDS_ROOT: ClassVar[bool] = False

    name: str = "rosbag"
    near: float = 0.05
    far: float = 12.0
    bags: list[str] = field(default_factory=list)
    gt_mesh: str | None = None
    trajectories: int | None = None

    def check(self) -> None:
        if isinstance(self.bags, str) or not self.bags:
            raise ValueError(f"dataset.bags={self.bags!r} must be a non-empty list of bag paths")
        self.bags = [str(b) for b in self.bags]
        t, count = self.trajectories, len(self.bags)
        if t is not None and (not is_int(t) or t < 1 or (count > 1 and t != count)):
            need = f"{count}, the number of bags (one trajectory each)" if count > 1 else ">= 1"
            raise ValueError(f"dataset.trajectories={t!r} must be null or {need}")
        self.check_topics()


class BagScene(NamedTuple):
    """All bags' frames: (train, test) views, ``segments[b]`` = bag b's [start, end) range in
    train, and ``stamps`` float64 [N_train] seconds since each frame's bag's first frame (the
    bag's own rhythm, for streaming frames online)."""

    train: Views
    test: Views
    segments: list[tuple[int, int]]
    stamps: np.ndarray


def frame_names(bags: list[str], indices: list[np.ndarray]) -> list[str]:
    """``<bag stem>_<image index>`` per frame (the index among the bag's colour images in stamp
    order), file-name safe; bags whose stems collide are told apart by their position,
    ``<b>_<stem>_<i>``."""
    stems = [re.sub(r"[^A-Za-z0-9_.-]+", "_", Path(b.rstrip("/")).stem) or "bag" for b in bags]
    if len(set(stems)) < len(stems):
        stems = [f"{b}_{stem}" for b, stem in enumerate(stems)]
    return [f"{stem}_{i:06d}" for stem, idx in zip(stems, indices) for i in idx]


def _gather(bags: list[BagFrames], idx: np.ndarray, key: str) -> np.ndarray:
    """Rows ``idx`` (ascending, into the bags' frames one after another) of each bag's ``key``,
    copied once: no array of every frame of every bag is built."""
    starts = np.cumsum([0, *[len(b.stamps) for b in bags]])
    parts = [
        getattr(b, key)[idx[(idx >= a) & (idx < e)] - a]
        for b, a, e in zip(bags, starts[:-1], starts[1:])
    ]
    return np.concatenate(parts)


def _views(idx: np.ndarray, bags: list[BagFrames], names: list[str], s: RosbagConfig) -> Views:
    """Frames ``idx`` of the concatenated bags as Views with Blender poses."""
    cameras = [b._replace(camera=np.tile(np.float32(b.camera), (len(b.stamps), 1))) for b in bags]
    k = _gather(cameras, idx, "camera")
    ends = np.cumsum([len(b.stamps) for b in bags])
    height, width = bags[0].images.shape[1:3]
    return Views(
        images=_gather(bags, idx, "images"),
        poses=(_gather(bags, idx, "poses") @ OPTICAL_TO_BLENDER).astype(np.float32),
        focal=float(k[0, 0]) if len(k) else float(bags[0].camera[0]),
        height=height,
        width=width,
        near=float(s.near),
        far=float(s.far),
        names=[names[i] for i in idx],
        depths=None if bags[0].depths is None else _gather(bags, idx, "depths"),
        file_bytes=_gather(bags, idx, "sizes"),
        intrinsics=k,
        source=np.searchsorted(ends, idx, side="right").astype(np.int64),
    )


def _hold_out(s: RosbagConfig, counts: list[int]) -> tuple[np.ndarray, np.ndarray]:
    """(train, test) indices into all bags' frames: over the whole sequence, or per trajectory
    (``RosbagConfig.trajectories``)."""
    if s.trajectories is None:
        return hold_out(sum(counts), s.hold_every)
    if len(counts) > 1:
        labels = np.repeat(np.arange(len(counts)), counts)
    elif not s.trajectories <= counts[0]:
        raise DatasetError(
            f"{s.bags[0]}: {counts[0]} frame(s) cannot make "
            f"dataset.trajectories={s.trajectories} trajectories"
        )
    else:
        labels = trajectory_labels(counts[0], s.trajectories)
    return hold_out_by_trajectory(labels, s.hold_every)


def read_bags(s: RosbagConfig) -> BagScene:
    """Every bag of ``s.bags`` as (train, test) views with each bag's segment (module doc).

    Raises:
        DatasetError: as ``read_bag``; bags whose images differ in size; too few frames for a
            training view.
    """
    bags = [read_bag(b, s, s.downscale) for b in s.bags]
    shapes = {b.images.shape[1:3] for b in bags}
    if len(shapes) > 1:
        sizes = ", ".join(
            f"{p}: {b.images.shape[2]}x{b.images.shape[1]}" for p, b in zip(s.bags, bags)
        )
        raise DatasetError(f"dataset.bags: the downscaled images differ in size ({sizes})")
    counts = [len(b.stamps) for b in bags]
    train, test = _hold_out(s, counts)
    if len(train) == 0:
        raise DatasetError(
            f"{s.bags[0]}: {sum(counts)} frame(s) leave no training view with "
            f"hold_every={s.hold_every}"
        )
    names = frame_names(s.bags, [b.index for b in bags])
    starts = np.cumsum([0, *counts])
    segments = [
        (int(np.searchsorted(train, a)), int(np.searchsorted(train, b)))
        for a, b in zip(starts[:-1], starts[1:])
    ]
    rel = np.concatenate([(b.stamps - b.stamps[0]) / 1e9 for b in bags])
    views = _views(train, bags, names, s)
    views.stamps = rel[train]
    return BagScene(views, _views(test, bags, names, s), segments, rel[train])


def read(cfg: RosbagConfig, cache_dir: Path) -> tuple[Views, Views]:
    """(train, test) of ``read_bags``, the form every dataset reader returns."""
    scene = read_bags(cfg)
    return scene.train, scene.test


def check_agents(s: RosbagConfig, agents: int) -> None:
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


def arrivals(stamps: np.ndarray, round_s: float) -> np.ndarray:
    """Round in which each frame arrives when a bag is replayed at its own pace, one round per
    ``round_s`` seconds: ``k_n = ⌊t_n / round_s⌋`` with t_n the frame's ``BagScene.stamps``
    (seconds since its bag's first frame).

    Raises:
        ValueError: ``round_s`` is not a finite number > 0.
    """
    if not (is_number(round_s) and 0.0 < round_s < math.inf):
        raise ValueError(f"round_s={round_s!r} must be a finite number > 0")
    return np.floor(np.asarray(stamps, dtype=np.float64) / round_s + 1e-9).astype(np.int64)
