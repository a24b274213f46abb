"""The dataset readers' registry: each reader's settings (its schema), how it is read, and the
entry point that turns a dataset config into views.

A new reader is a module with a function returning (train, test) ``Views``, a schema here (a
``DatasetConfig`` subclass with a docstring per field) and one ``DATASETS`` entry.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import ClassVar

import numpy as np

from ddnerf.data.config import DatasetConfig, HoldOut, NearFar, check_int
from ddnerf.data.partition import select_views
from ddnerf.data.readers.blender import load_blender
from ddnerf.data.readers.eyeful import load_eyeful
from ddnerf.data.readers.llff import load_llff
from ddnerf.data.readers.nerfstudio import load_nerfstudio
from ddnerf.data.readers.replica import load_replica
from ddnerf.data.ros.bag import RosbagSettings, load_rosbag
from ddnerf.data.scenes.apartment import ApartmentSettings, generate_apartment
from ddnerf.data.scenes.procedural import generate_procedural, scene_params
from ddnerf.data.scenes.room import generate_room, room_params
from ddnerf.data.views import Views


@dataclass
class ProceduralConfig(DatasetConfig, NearFar):
    """The built-in procedural scene (``dataset=procedural``), generated from a seed: the
    default, so that a first run needs no download.

    Attributes:
        resolution: image side in pixels (>= 8); 64 keeps CPU runs fast.
        train_views: number of training cameras (>= 1); 72, so that each of the default
            run's three agents holds 24: with 36 the held-out views of the hardest of five scene
            seeds stayed near 24.5-25.0 dB however long the agents trained.
        scene_seed: seed of the scene and of its training cameras.
    """

    NEEDS_ROOT: ClassVar[bool] = False

    name: str = "procedural"
    resolution: int = 64
    train_views: int = 72
    scene_seed: int = 0

    def __post_init__(self) -> None:
        super().__post_init__()
        self.check_near_far()
        check_int("resolution", self.resolution, 8)
        check_int("train_views", self.train_views, 1)


def procedural_root(cfg: ProceduralConfig, cache_dir: Path) -> Path:
    """Folder of the procedural scene: ``cfg.root`` or ``cache_dir/procedural_s<seed>_<hash>``.

    The hash covers every scene parameter, so different settings never share a folder.
    """
    if cfg.root:
        return Path(cfg.root)
    params = scene_params(
        cfg.scene_seed, cfg.resolution, cfg.train_views, _procedural_tests(cfg), cfg.near, cfg.far
    )
    return _hashed(Path(cache_dir), "procedural", cfg.scene_seed, params)


def _hashed(cache_dir: Path, kind: str, seed: int, params: dict) -> Path:
    """``cache_dir/<kind>_s<seed>_<first 10 hex digits of the SHA-1 of params>``."""
    digest = hashlib.sha1(json.dumps(params, sort_keys=True).encode()).hexdigest()[:10]
    return cache_dir / f"{kind}_s{seed}_{digest}"


def _procedural_tests(cfg: ProceduralConfig) -> int:
    """Test cameras the procedural scene is generated with (8 when all are asked for)."""
    return cfg.test_views or 8


def _generate_procedural(cfg: ProceduralConfig, cache_dir: Path) -> Path:
    """Generate (or reuse) the procedural scene and return its Blender-layout folder."""
    return generate_procedural(
        procedural_root(cfg, cache_dir),
        seed=cfg.scene_seed,
        resolution=cfg.resolution,
        train_views=cfg.train_views,
        test_views=_procedural_tests(cfg),
        near=cfg.near,
        far=cfg.far,
    )


def room_root(cfg: RoomConfig, cache_dir: Path) -> Path:
    """Folder of the generated room: ``cfg.root`` or ``cache_dir/room_s<seed>_<hash>``.

    The hash covers every room parameter (``room.room_params``), so different settings never
    share a folder.
    """
    if cfg.root:
        return Path(cfg.root)
    params = room_params(cfg.scene_seed, cfg.resolution, cfg.frames, cfg.trajectories)
    return _hashed(Path(cache_dir), "room", cfg.scene_seed, params)


def _generate_room(cfg: RoomConfig, cache_dir: Path) -> Path:
    """Generate (or reuse) the room and return its NICE-SLAM Replica-layout folder."""
    return generate_room(
        room_root(cfg, cache_dir),
        seed=cfg.scene_seed,
        width=cfg.resolution,
        frames=cfg.frames,
        trajectories=cfg.trajectories,
    )


@dataclass
class ReplicaConfig(DatasetConfig, NearFar, HoldOut):
    """An RGB-D sequence in NICE-SLAM's Replica or Apartment layout (``dataset=replica``,
    ``data/readers/replica.py``); "downscale" keeps the depth pixel nearest each block's centre.

    Attributes:
        depth_scale: PNG depth units per metre (> 0); null takes ``scale`` from
            ``cam_params.json``, else the layout's default (Replica 6553.5, Apartment 1000).
        gt_mesh: ground-truth mesh (PLY/OBJ) for the mesh metrics of RGB-D mapping, e.g.
            Replica's ``office0_mesh.ply``; null: no mesh metrics.
        trajectories: T, the sequence is T trajectories of equal length one after another
            (one per robot, with the "contiguous" partition): each holds out its own frames 0,
            k, 2k, ... (``partition.hold_out_by_trajectory``), so every robot keeps exactly its
            trajectory's training frames; null holds out every k-th frame of the whole sequence.
        frame_store: null keeps every frame as float32; "memory" keeps colour as uint8 and
            depth as uint16 in memory; a folder keeps them there in an unlinked file read per
            batch (long sequences: 2000 frames at 1200 x 680 in 0.35 GB of RSS).
    """

    name: str = "replica"
    depth_scale: float | None = None
    gt_mesh: str | None = None
    trajectories: int | None = None
    frame_store: str | None = None

    def __post_init__(self) -> None:
        super().__post_init__()
        self.check_near_far()
        self.check_hold_out()
        scale = self.depth_scale
        if scale is not None and (isinstance(scale, bool) or not 0.0 < scale < math.inf):
            raise ValueError(f"dataset.depth_scale={scale!r} must be null or a finite number > 0")


def _read_replica(cfg: ReplicaConfig, cache_dir: Path) -> tuple[Views, Views]:
    return load_replica(
        cfg.root, cfg.downscale, cfg.hold_every, cfg.near, cfg.far, cfg.depth_scale,
        trajectories=cfg.trajectories, frame_store=cfg.frame_store,
    )


@dataclass
class RoomConfig(DatasetConfig, NearFar, HoldOut):
    """The built-in three-zone room (``dataset=room``, ``data/scenes/room.py``), generated from a
    seed in the Replica layout, with one trajectory per zone and its own ground-truth mesh.

    Attributes:
        resolution: image width (>= 16; height 0.75 x width).
        frames: frames per trajectory (>= 2); 40 at 80x60 generates in seconds. A ``frames``
            divisible by ``hold_every`` leaves every trajectory the same number of training
            views, so a "contiguous" partition gives each agent exactly its trajectory.
        trajectories: number of trajectories, 1..3, trajectory a exploring zone a (left,
            middle, right); one per agent with the "contiguous" partition.
        scene_seed: seed of the room's furniture, colours and trajectory phases.
        gt_mesh: ground-truth mesh for the mesh metrics; null uses the room's own mesh.ply.
        frame_store: as for ``replica``.
    """

    NEEDS_ROOT: ClassVar[bool] = False

    name: str = "room"
    resolution: int = 80
    frames: int = 40
    trajectories: int = 3
    scene_seed: int = 0
    gt_mesh: str | None = None
    frame_store: str | None = None

    def __post_init__(self) -> None:
        super().__post_init__()
        self.check_near_far()
        self.check_hold_out()
        check_int("resolution", self.resolution, 16)
        check_int("frames", self.frames, 2)
        check_int("trajectories", self.trajectories, 1)
        if self.trajectories > 3:
            raise ValueError(
                f"dataset.trajectories={self.trajectories!r} must be 1, 2 or 3 (one per room zone)"
            )


def _read_room(cfg: RoomConfig, cache_dir: Path) -> tuple[Views, Views]:
    # the room's PNGs are written with its own scale, so a depth scale does not apply
    folder = _generate_room(cfg, cache_dir)
    return load_replica(
        folder, cfg.downscale, cfg.hold_every, cfg.near, cfg.far, frame_store=cfg.frame_store
    )


@dataclass
class ApartmentConfig(DatasetConfig, NearFar, HoldOut):
    """A generated apartment (``dataset=apartment``, ``data/scenes/apartment.py``): a seeded floor
    plan of 2-6 rooms with corridors, doorways and furniture, one exploring robot per zone,
    exact RGB-D and a ground-truth mesh, in the Replica layout. The settings are
    ``apartment.ApartmentSettings``' (their docstring there).

    Attributes:
        scene_seed: seed of the plan, furniture, colours and trajectories.
        rooms: number of rooms, 2..6; null draws it from the seed.
        outline: "rect", "L", "U" or "any" (drawn from the seed).
        size_x: extent along x, metres (3..15); null draws it.
        size_y: extent along y, metres (3..8); null draws it.
        corridor: cut a corridor the rooms open onto, when the plan has room for it.
        trajectories: robots, one per zone of connected rooms (1..6); each holds out its own
            frames, so the "contiguous" partition gives robot t exactly its trajectory.
        frames: frames per trajectory (>= 2).
        resolution: image width (>= 16; height 0.75 x width).
        fov: horizontal field of view, degrees.
        clearance: least distance from every camera to every surface, metres.
        door_width: doorway width, metres.
        camera_height: mean camera height, metres.
        gt_mesh: ground-truth mesh for the mesh metrics; null uses the apartment's own.
        frame_store: as for ``replica``.
    """

    NEEDS_ROOT: ClassVar[bool] = False

    name: str = "apartment"
    partition: str = "contiguous"
    white_background: bool = False
    test_views: int | None = None
    near: float = 0.05
    far: float = 20.0
    scene_seed: int = 0
    rooms: int | None = None
    outline: str = "any"
    size_x: float | None = None
    size_y: float | None = None
    corridor: bool = True
    trajectories: int = 3
    frames: int = 75
    resolution: int = 80
    fov: float = 90.0
    clearance: float = 0.3
    door_width: float = 1.0
    camera_height: float = 1.4
    gt_mesh: str | None = None
    frame_store: str | None = None

    def __post_init__(self) -> None:
        super().__post_init__()
        self.check_near_far()
        self.check_hold_out()
        check_int("resolution", self.resolution, 16)
        try:
            self.settings()
        except ValueError as e:  # the generator names the field; the config names its group
            raise ValueError(f"dataset.{e}") from None

    def settings(self) -> ApartmentSettings:
        """What the generator builds."""
        own = ("rooms", "outline", "size_x", "size_y", "corridor", "trajectories", "frames")
        own += ("fov", "clearance", "door_width", "camera_height")
        kw = {n: getattr(self, n) for n in own}
        width, height = self.resolution, round(0.75 * self.resolution)
        return ApartmentSettings(seed=self.scene_seed, width=width, height=height, **kw)


def apartment_root(cfg: ApartmentConfig, cache_dir: Path) -> Path:
    """Folder of the generated apartment: ``cfg.root`` or ``cache_dir/apartment_s<seed>_<hash>``
    (the hash covers every setting of the generator)."""
    if cfg.root:
        return Path(cfg.root)
    params = dataclasses.asdict(cfg.settings())
    return _hashed(Path(cache_dir), "apartment", cfg.scene_seed, params)


def _generate_apartment(cfg: ApartmentConfig, cache_dir: Path) -> Path:
    return generate_apartment(apartment_root(cfg, cache_dir), cfg.settings())


def _read_apartment(cfg: ApartmentConfig, cache_dir: Path) -> tuple[Views, Views]:
    return load_replica(
        _generate_apartment(cfg, cache_dir), cfg.downscale, cfg.hold_every, cfg.near, cfg.far,
        trajectories=cfg.trajectories, frame_store=cfg.frame_store,
    )


def _blender_splits(folder: Path, cfg: ProceduralConfig | BlenderConfig) -> tuple[Views, Views]:
    kw = {"downscale": cfg.downscale, "white_background": cfg.white_background}
    kw.update(near=cfg.near, far=cfg.far)
    return load_blender(folder, "train", **kw), load_blender(folder, "test", **kw)


def _read_procedural(cfg: ProceduralConfig, cache_dir: Path) -> tuple[Views, Views]:
    return _blender_splits(_generate_procedural(cfg, cache_dir), cfg)


@dataclass
class BlenderConfig(DatasetConfig, NearFar):
    """A NeRF-synthetic (Blender) scene at ``root`` (``dataset=blender``,
    ``data/readers/blender.py``)."""

    name: str = "blender"

    def __post_init__(self) -> None:
        super().__post_init__()
        self.check_near_far()


def _read_blender(cfg: BlenderConfig, cache_dir: Path) -> tuple[Views, Views]:
    return _blender_splits(Path(cfg.root), cfg)


@dataclass
class LLFFConfig(DatasetConfig, HoldOut):
    """A forward-facing LLFF scene (``dataset=llff``, ``data/readers/llff.py``); its ray bounds come
    from ``poses_bounds.npy`` (or NDC's 0 and 1), and "downscale" is relative to full
    resolution and picks ``images_{downscale}/``.

    Attributes:
        ndc: sample rays in normalised device coordinates (forward-facing scenes).
    """

    name: str = "llff"
    ndc: bool = True

    def __post_init__(self) -> None:
        super().__post_init__()
        self.check_hold_out()


def _read_llff(cfg: LLFFConfig, cache_dir: Path) -> tuple[Views, Views]:
    return load_llff(cfg.root, cfg.downscale, cfg.hold_every, cfg.ndc)


@dataclass
class NerfstudioConfig(DatasetConfig, NearFar, HoldOut):
    """A nerfstudio / instant-ngp ``transforms.json`` capture (``dataset=nerfstudio``,
    ``data/readers/nerfstudio.py``); without split lists, every ``hold_every``-th image is a test
    view."""

    name: str = "nerfstudio"

    def __post_init__(self) -> None:
        super().__post_init__()
        self.check_near_far()
        self.check_hold_out()


def _read_nerfstudio(cfg: NerfstudioConfig, cache_dir: Path) -> tuple[Views, Views]:
    return load_nerfstudio(
        cfg.root, cfg.downscale, cfg.hold_every, cfg.white_background, cfg.near, cfg.far
    )


@dataclass
class EyefulConfig(DatasetConfig, NearFar):
    """A VR-NeRF Eyeful Tower capture, ``cameras.json`` + ``splits.json`` (``dataset=eyeful``,
    ``data/readers/eyeful.py``).

    Attributes:
        images: image folder under root, e.g. "images-jpeg-2k"; null picks the smallest JPEG
            folder present (see ``eyeful.IMAGE_FOLDERS``).
    """

    name: str = "eyeful"
    images: str | None = None

    def __post_init__(self) -> None:
        super().__post_init__()
        self.check_near_far()


def _read_eyeful(cfg: EyefulConfig, cache_dir: Path) -> tuple[Views, Views]:
    return load_eyeful(cfg.root, cfg.images, cfg.downscale, cfg.white_background, cfg.near, cfg.far)


@dataclass
class RosbagConfig(DatasetConfig, NearFar, HoldOut):
    """One rosbag per robot, or one bag for the whole team (``dataset=rosbag``,
    ``data/ros/bag.py``, read with the ``rosbags`` library: no ROS install). The settings below
    are ``rosbag.RosbagSettings``' (their docstring there); "downscale", "hold_every", "near"
    and "far" as for every reader.

    Attributes:
        bags: one entry per robot (ROS 1 ``.bag``, ROS 2 folder, ``.mcap``); agent i reads
            entry i. A single bag is split among the agents by ``partition``.
        color_topic: ``sensor_msgs/Image`` or ``CompressedImage`` topic of the colour camera.
        info_topic: its ``sensor_msgs/CameraInfo`` topic (intrinsics, distortion, size).
        depth_topic: aligned depth (16UC1 mm or 32FC1 m); null: colour only.
        pose_topic: ``PoseStamped``/``Odometry``/... topic of the camera's pose; null: /tf.
        pose_axes: "optical" or "body" axes of ``pose_topic``'s frame.
        pose_frame: the frame ``pose_topic`` gives when it is not the camera (e.g. base_link).
        world_frame: tf's shared world frame (every robot's must be the same).
        camera_frame: the colour camera's optical frame in tf.
        max_dt: seconds within which an image takes a pose and a depth image.
        max_skipped: fraction of images that may lack them (skipped); more is an error.
        gt_mesh: ground-truth mesh (PLY/OBJ) for the mesh metrics of RGB-D mapping.
    """

    NEEDS_ROOT: ClassVar[bool] = False

    name: str = "rosbag"
    near: float = 0.05
    far: float = 12.0
    bags: list[str] = field(default_factory=list)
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
    gt_mesh: str | None = None

    def __post_init__(self) -> None:
        super().__post_init__()
        self.check_near_far()
        self.check_hold_out()
        self.settings()  # the reader's own checks, before any agent starts

    def settings(self) -> RosbagSettings:
        """What the reader reads."""
        names = [f.name for f in dataclasses.fields(RosbagSettings)]
        return RosbagSettings(**{n: getattr(self, n) for n in names})


def _read_rosbag(cfg: RosbagConfig, cache_dir: Path) -> tuple[Views, Views]:
    return load_rosbag(cfg.settings())


@dataclass(frozen=True)
class DatasetKind:
    """One reader: its settings' schema, the function ``(cfg, cache_dir) -> (train split, whole
    test split)``, and for generated scenes the function that writes the scene first (once, by
    one process per machine) and returns its folder."""

    config: type[DatasetConfig]
    read: Callable[..., tuple[Views, Views]]
    generate: Callable[..., Path] | None = None


DATASETS: dict[str, DatasetKind] = {
    "procedural": DatasetKind(ProceduralConfig, _read_procedural, _generate_procedural),
    "blender": DatasetKind(BlenderConfig, _read_blender),
    "llff": DatasetKind(LLFFConfig, _read_llff),
    "nerfstudio": DatasetKind(NerfstudioConfig, _read_nerfstudio),
    "eyeful": DatasetKind(EyefulConfig, _read_eyeful),
    "replica": DatasetKind(ReplicaConfig, _read_replica),
    "room": DatasetKind(RoomConfig, _read_room, _generate_room),
    "apartment": DatasetKind(ApartmentConfig, _read_apartment, _generate_apartment),
    "rosbag": DatasetKind(RosbagConfig, _read_rosbag),
}
"""Dataset name -> its reader; ``conf/dataset/*.yaml`` are presets of these."""

def prepare_scene(cfg: DatasetConfig, cache_dir: Path) -> None:
    """Write a generated scene to ``cache_dir`` if the dataset is generated; else nothing."""
    generate = DATASETS[cfg.name].generate
    if generate is not None:
        generate(cfg, Path(cache_dir))


def evenly_spaced(n_total: int, count: int) -> np.ndarray:
    """``count`` indices ``⌊i N / count + ½⌋``, i = 0..count-1 (lego, 8 of 200: 0, 25, ..., 175)."""
    if not 1 <= count <= n_total:
        raise ValueError(f"test_views={count} must be in [1, {n_total}] (views in the test split)")
    return np.floor(np.arange(count) * n_total / count + 0.5).astype(np.int64)


def load_dataset(cfg: DatasetConfig, cache_dir: Path) -> tuple[Views, Views]:
    """Load (train, test) views as configured.

    Train is the train split, reduced to ``cfg.num_views`` by ``select_views`` when set.
    Test is ``cfg.test_views`` evenly spaced views of the test split (``evenly_spaced``), or
    the whole test split when ``cfg.test_views`` is None.

    Args:
        cfg: dataset configuration.
        cache_dir: folder for generated data (the procedural scene, the room); created if
            needed.

    Raises:
        DatasetError: the scene on disk is missing or malformed.
        ValueError: more views requested than the split holds.
    """
    train, test = DATASETS[cfg.name].read(cfg, Path(cache_dir))
    if cfg.num_views is not None:
        if cfg.num_views > len(train):
            raise ValueError(
                f"dataset.num_views={cfg.num_views} exceeds the {len(train)} views of the "
                f"training split of {cfg.root or cfg.name}"
            )
        train = train.subset(select_views(train.poses, cfg.num_views))
    if cfg.test_views is not None:
        test = test.subset(evenly_spaced(len(test), cfg.test_views))
    return train, test
