"""Reader for RGB-D sequences in NICE-SLAM's Replica and Apartment (Azure Kinect) layouts.

# Shapes: N frames, H image height, W image width, d downscale factor.

On disk, NICE-SLAM Replica (also what ``room.generate_room`` writes)::

    root/results/frame000000.jpg   colour, 8 bit
    root/results/depth000000.png   uint16 z-depth, metres = value / scale, 0 = no measurement
    root/traj.txt                  per frame one line of 16 numbers: row-major 4x4 camera-to-world
    root/traj_true.txt             optional, the same for the true poses when traj.txt holds what
                                   the robot believes (read as ``Views.true_poses``)

NICE-SLAM Apartment (Azure Kinect)::

    root/color/00000.jpg
    root/depth/00000.png
    root/scene/trajectory.log      per frame a header line "id id fitness", then 4 lines of 4

Optionally ``cam_params.json`` in root or its parent (Co-SLAM's format)::

    {"camera": {"w": 1200, "h": 680, "fx": 600.0, "fy": 600.0, "cx": 599.5, "cy": 339.5,
                "scale": 6553.5}}

Conventions: the files' camera-to-world poses are OpenCV's (x right, y down, z forward); ddnerf's
Blender pose negates the y and z columns. Their principal point counts pixel centres at integers;
ddnerf's at u + ½, so ``c_x = cx + ½`` and ``c_y = cy + ½``. Depth is z-depth, as in ``views``.
Frames are sorted by file name, which is the camera's trajectory order; frame i's depth image is
the one with the same name after its prefix ("frame"/"depth" for Replica, none for Apartment).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np

from ddnerf.data.config import RGBD, DatasetConfig, HoldOut, NearFar
from ddnerf.data.frames import EncodedFrames, FrameBuffer
from ddnerf.data.partition import hold_out, hold_out_by_trajectory, trajectory_labels
from ddnerf.data.readers.files import (
    area_downscale,
    check_downscale,
    check_pose,
    crop_to_multiple,
    downscale_nearest,
    read_colour_u8,
    read_depth,
    read_rgba,
    scene_folder,
)
from ddnerf.data.readers.replica_layout import (
    detect_layout,
    pair_files,
    read_camera,
    read_trajectory,
    read_true_trajectory,
)
from ddnerf.data.views import DatasetError, Views

log = logging.getLogger("ddnerf")

def _check_sizes(
    colour: Path,
    depth: Path,
    rgb: np.ndarray,
    z: np.ndarray,
    first: tuple[Path, tuple[int, ...]] | None,
    camera: dict,
    source: str,
) -> None:
    """Frame sizes: as the ``first`` frame's (path, (H, W)), else the camera's, and the depth's."""
    wh = f"{rgb.shape[1]}x{rgb.shape[0]}"
    if first is not None and rgb.shape[:2] != first[1]:
        raise DatasetError(
            f"{colour}: image is {wh}, {first[0].name} is {first[1][1]}x{first[1][0]}"
        )
    if first is None and rgb.shape[:2] != (camera["h"], camera["w"]):
        raise DatasetError(f"{colour}: image is {wh}, {source} says {camera['w']}x{camera['h']}")
    if z.shape != rgb.shape[:2]:
        raise DatasetError(
            f"{depth}: depth image is {z.shape[1]}x{z.shape[0]}, colour image {colour.name} is {wh}"
        )


class Frames(NamedTuple):
    """The frames kept (a depth measurement), downscaled: indices into the sequence, images
    float32 [H, W, 3], depths float32 [H, W] metres (per-frame arrays, or a frame store of
    all of them), file sizes in bytes (colour + depth)."""

    kept: list[int]
    images: list[np.ndarray] | EncodedFrames
    depths: list[np.ndarray] | EncodedFrames
    sizes: list[int]


def _read_frames(
    pairs: list[tuple[Path, Path]], camera: dict, source: str, scale: float, factor: int
) -> Frames:
    """Read, check and downscale every frame; skip (with a warning) all-zero depth images."""
    kept, images, depths, sizes = [], [], [], []
    first = None
    for i, (colour, depth) in enumerate(pairs):
        rgb = read_rgba(colour)[..., :3]
        z = read_depth(depth, scale)
        _check_sizes(colour, depth, rgb, z, first, camera, source)
        if first is None:
            first = (colour, rgb.shape[:2])
            check_downscale(colour, first[1], factor)
        if not z.any():
            log.warning("%s: depth image is all zero (no measurement); frame skipped", depth)
            continue
        kept.append(i)
        images.append(area_downscale(np.ascontiguousarray(crop_to_multiple(rgb, factor)), factor))
        depths.append(downscale_nearest(z, factor))
        sizes.append(colour.stat().st_size + depth.stat().st_size)
    return Frames(kept, images, depths, sizes)


def _read_encoded(
    pairs: list[tuple[Path, Path]],
    camera: dict,
    source: str,
    scale: float,
    factor: int,
    folder: str | Path | None,
) -> Frames:
    """``_read_frames`` into a frame store (``frames``): colour uint8 (area-downscaled in uint8),
    depth uint16, decoded as ``value / 255`` and ``value / scale``; in memory (``folder`` None)
    or in files mapped from ``folder``."""
    kept, sizes, first, stores = [], [], None, None
    try:
        for i, (colour, depth) in enumerate(pairs):
            rgb, z = read_colour_u8(colour), read_depth(depth, None)
            _check_sizes(colour, depth, rgb, z, first, camera, source)
            if first is None:
                first = (colour, rgb.shape[:2])
                if min(first[1]) < factor:
                    raise DatasetError(f"{colour}: downscale {factor} exceeds the image size")
                h, w = (n // factor for n in rgb.shape[:2])
                stores = (
                    FrameBuffer(len(pairs), (h, w, 3), np.uint8, folder),
                    FrameBuffer(len(pairs), (h, w), np.uint16, folder),
                )
            if not z.any():
                log.warning("%s: depth image is all zero (no measurement); frame skipped", depth)
                continue
            small = area_downscale(np.ascontiguousarray(crop_to_multiple(rgb, factor)), factor)
            stores[0].put(len(kept), small)
            stores[1].put(len(kept), downscale_nearest(z, factor))
            kept.append(i)
            sizes.append(colour.stat().st_size + depth.stat().st_size)
        images = stores[0].finish(len(kept), 255.0, wide=False)
        depths = stores[1].finish(len(kept), scale, wide=True)
    finally:
        for store in stores or ():
            store.close()
    return Frames(kept, images, depths, sizes)


def load_replica(
    root: str | Path,
    downscale: int = 1,
    hold_every: int = 8,
    near: float = 0.05,
    far: float = 12.0,
    depth_scale: float | None = None,
    trajectories: int | None = None,
    frame_store: str | Path | None = None,
) -> tuple[Views, Views]:
    """Load an RGB-D sequence (layouts in the module doc) as (train, test) views.

    Frames whose depth image is all zero are skipped with a warning. Of the rest, in sequence
    order, frames 0, k, 2k, ... (k = ``hold_every``) are the test split and the others train;
    both keep the sequence (trajectory) order. With ``trajectories`` = T, the sequence is T
    trajectories one after another (``partition.trajectory_labels`` of all its frames) and each
    holds out its own frames 0, k, 2k, ... (``partition.hold_out_by_trajectory``), so that
    ``contiguous`` gives agent t the training frames of trajectory t (if no frame of the
    sequence is skipped). Downscaling by d crops the image to a multiple of d (floor), averages
    colour over d x d blocks (``cv2.INTER_AREA``), keeps the depth of the pixel nearest each
    block's centre (``downscale_nearest``) and divides f_x, f_y, c_x,
    c_y by d.

    Args:
        root: sequence folder.
        downscale: integer factor d >= 1.
        hold_every: k >= 2, see above.
        near: near bound stored in the views, metres.
        far: far bound stored in the views, metres.
        depth_scale: PNG depth units per metre; None takes ``cam_params.json``'s ``scale`` or
            the layout's default (6553.5 for Replica, 1000 for Apartment).
        trajectories: None (one hold-out over the whole sequence) or T >= 1, see above.
        frame_store: None: images and depths as float32 arrays; "memory": kept as read, colour
            uint8 and depth uint16, decoded where used (``frames.EncodedFrames``; a downscaled
            colour is averaged in uint8); a folder: the same in files mapped from there.

    Returns:
        (train, test) with images, depths in metres, Blender-convention poses and intrinsics.

    Raises:
        DatasetError: one line naming the file (and line) for missing or undecodable images,
            unpaired colour and depth files, sizes that differ (from each other, the camera's
            w x h or the colour image), a trajectory of another length than the frames, a
            malformed or non-rigid pose, or when every depth image is all zero.
        ValueError: ``depth_scale`` not a finite number > 0, ``hold_every`` < 2, or
            ``trajectories`` not in 1..(number of frames).
    """
    if depth_scale is not None and not 0.0 < depth_scale < math.inf:
        raise ValueError(f"depth_scale={depth_scale!r} must be a finite number > 0")
    root = scene_folder(root, downscale)
    factor = int(downscale)
    layout = detect_layout(root)
    pairs = pair_files(root, layout)
    trajectory = root / layout.trajectory
    poses = read_trajectory(trajectory, layout)
    if len(poses) != len(pairs):
        raise DatasetError(
            f"{trajectory}: {len(poses)} poses for {len(pairs)} frames "
            f"(colour images {root / layout.colour})"
        )
    for c2w, where in poses:
        check_pose(c2w, trajectory, where)
    truth = read_true_trajectory(root, layout, len(poses))
    camera, source = read_camera(root, layout)
    scale = camera["scale"] if depth_scale is None else float(depth_scale)
    if frame_store is None:
        frames = _read_frames(pairs, camera, source, scale, factor)
    else:
        folder = None if str(frame_store) == "memory" else frame_store
        frames = _read_encoded(pairs, camera, source, scale, factor, folder)
    if not frames.kept:
        raise DatasetError(f"{root}: every depth image is all zero; no frame to load")
    if trajectories is None:
        train, test = hold_out(len(frames.kept), hold_every)
    else:
        labels = trajectory_labels(len(pairs), trajectories)[frames.kept]
        train, test = hold_out_by_trajectory(labels, hold_every)
    if len(train) == 0:
        raise DatasetError(
            f"{root}: {len(frames.kept)} frame(s) leave no training view with "
            f"hold_every={hold_every}"
        )
    c2w = np.stack([poses[i][0] for i in frames.kept])
    true_c2w = None if truth is None else np.stack([truth[i] for i in frames.kept])
    names = [pairs[i][0].stem for i in frames.kept]
    split = [_views(idx, c2w, names, camera, factor, frames, (near, far), true_c2w)
             for idx in (train, test)]
    return split[0], split[1]


def _views(
    idx: np.ndarray,
    c2w: np.ndarray,
    names: list[str],
    camera: dict,
    factor: int,
    frames: Frames,
    bounds: tuple[float, float],
    true_c2w: np.ndarray | None = None,
) -> Views:
    """Kept frames ``idx`` as Views (stacked straight from the per-frame arrays, so a split costs
    one copy): Blender poses from the OpenCV ``c2w`` [N, 4, 4] (and true poses from
    ``true_c2w``, when given), intrinsics ``(fx, fy, cx + ½, cy + ½) / d``, ``bounds`` = (near,
    far)."""
    c2w = _blender(c2w[idx])
    k = np.array([camera["fx"], camera["fy"], camera["cx"] + 0.5, camera["cy"] + 0.5]) / factor
    height, width = frames.images[0].shape[:2]
    return Views(
        images=_stack(frames.images, idx),
        poses=c2w.astype(np.float32),
        focal=float(k[0]),
        height=height,
        width=width,
        near=float(bounds[0]),
        far=float(bounds[1]),
        names=[names[i] for i in idx],
        depths=_stack(frames.depths, idx),
        file_bytes=np.asarray([frames.sizes[i] for i in idx], dtype=np.int64),
        intrinsics=np.tile(k.astype(np.float32), (len(idx), 1)),
        true_poses=None if true_c2w is None else _blender(true_c2w[idx]).astype(np.float32),
    )


def _blender(c2w: np.ndarray) -> np.ndarray:
    """OpenCV (y down, z forward) camera-to-world [N, 4, 4] -> Blender (y up, z backwards), in
    place."""
    c2w[:, :3, 1:3] *= -1.0
    return c2w


def _stack(frames: list[np.ndarray] | EncodedFrames, idx: np.ndarray) -> np.ndarray | EncodedFrames:
    """The frames ``idx``: stacked from per-frame arrays, or taken from a frame store."""
    if isinstance(frames, EncodedFrames):
        return frames.take(idx)
    return np.stack([frames[i] for i in idx])


@dataclass
class ReplicaConfig(DatasetConfig, NearFar, HoldOut, RGBD):
    """An RGB-D sequence in NICE-SLAM's Replica or Apartment layout (``dataset=replica``);
    "downscale" keeps the depth pixel nearest each block's centre.

    Attributes:
        depth_scale: PNG depth units per metre (> 0); null takes ``scale`` from
            ``cam_params.json``, else the layout's default (Replica 6553.5, Apartment 1000).
        trajectories: T, the sequence is T trajectories of equal length one after another
            (one per robot, with the "contiguous" partition): each holds out its own frames 0,
            k, 2k, ... (``partition.hold_out_by_trajectory``), so every robot keeps exactly its
            trajectory's training frames; null holds out every k-th frame of the whole sequence.
    """

    name: str = "replica"
    depth_scale: float | None = None
    trajectories: int | None = None

    def check(self) -> None:
        scale = self.depth_scale
        if scale is not None and (isinstance(scale, bool) or not 0.0 < scale < math.inf):
            raise ValueError(f"dataset.depth_scale={scale!r} must be null or a finite number > 0")


def read(cfg: ReplicaConfig, cache_dir: Path) -> tuple[Views, Views]:
    """(train, test) of the sequence at ``cfg.root``."""
    return load_replica(
        cfg.root, cfg.downscale, cfg.hold_every, cfg.near, cfg.far, cfg.depth_scale,
        trajectories=cfg.trajectories, frame_store=cfg.frame_store,
    )
