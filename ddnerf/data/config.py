"""What every dataset reader's settings share (the ``dataset`` config group).

Each reader's schema is a ``DatasetConfig`` subclass in the reader's own module
(``BlenderConfig`` in ``readers/blender.py``, ``RosbagConfig`` in ``ros/bag.py``,
``RoomConfig`` in ``scenes/room.py``, ...), registered with its ``read`` in ``data.DATASETS``
(``data/registry.py``); ``conf/dataset/*.yaml`` are presets of one schema each. A key that is
not a setting of the chosen reader is refused before any agent starts.

A schema is built from ``DatasetConfig`` and the shared bases it needs (``NearFar``,
``HoldOut``, ``RGBD``, ``PoseNoise``, ``Sensor``). Each class declares its checks once, in a
method ``check``; ``DatasetConfig.__post_init__`` runs every one of them (module
``run_checks``), so a reader cannot forget a shared check, and a reader's own ``check`` holds
only what is its own.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import ClassVar

from ddnerf.data.partition import PARTITIONS


@dataclass
class DatasetConfig:
    """Which scene to load, at what resolution, and how to split its views.

    Attributes:
        name: the reader, a key of ``data.DATASETS`` (choose it with ``dataset=<name>``).
        root: the scene folder. Generated scenes (procedural, room) take it as the folder to
            generate into; null generates into the run's cache folder under a name that hashes
            every scene setting.
        downscale: integer factor >= 1; images are shrunk with area averaging and the focal
            length divided accordingly (2 turns lego's 200x200 into 100x100).
        partition: how training views are split among agents, a key of
            ``data.PARTITIONS``: "interleave", "contiguous" (trajectory order) or "spatial"
            (one azimuth sector each).
        num_views: use only this many training views, chosen by farthest-point sampling of
            camera centres (sparse-view runs, ``partition.select_views``), then split among
            agents without overlap; null keeps all.
        test_views: number of evenly spaced test-split views used for evaluation; 8 on lego
            gives r_0, r_25, ..., r_175; null uses the whole test split.
        white_background: composite RGBA images on white (NeRF-synthetic convention) rather
            than black.
    """

    NEEDS_ROOT: ClassVar[bool] = True
    """Whether the scene is read from the folder ``root`` (generated scenes and bags are not)."""

    name: str = ""
    root: str | None = None
    downscale: int = 1
    partition: str = "spatial"
    num_views: int | None = None
    test_views: int | None = 8
    white_background: bool = True

    def __init_subclass__(cls, **kwargs) -> None:
        super().__init_subclass__(**kwargs)
        if "__post_init__" in vars(cls):
            raise TypeError(
                f"{cls.__name__}: put its checks in a method 'check'; DatasetConfig.__post_init__ "
                "runs every class's check"
            )

    def __post_init__(self) -> None:
        run_checks(self)

    def check(self) -> None:
        if self.NEEDS_ROOT and not self.root:
            raise ValueError(
                f"dataset.root is not set: dataset={self.name} needs dataset.root=PATH (its folder)"
            )
        if self.partition not in PARTITIONS:
            raise ValueError(
                f"dataset.partition={self.partition!r} is not valid; valid: {sorted(PARTITIONS)}"
            )
        check_int("downscale", self.downscale, 1)
        for field in ("num_views", "test_views"):
            value = getattr(self, field)
            if value is not None and (not is_int(value) or value < 1):
                raise ValueError(f"dataset.{field}={value!r} must be null or an integer >= 1")


@dataclass
class NearFar:
    """The ray segment of scenes whose cameras give no bounds of their own.

    Attributes:
        near: near bound of ray sampling, scene units (cameras of both built-in and Blender
            scenes sit at radius ~4 around an object of radius ~1.3).
        far: far bound of ray sampling, scene units, > near and finite.
    """

    near: float = 2.0
    far: float = 6.0

    def check(self) -> None:
        if not 0.0 < self.near < self.far < math.inf:
            raise ValueError(
                f"dataset.near={self.near!r}, dataset.far={self.far!r}: need 0 < near < far < inf"
            )


@dataclass
class HoldOut:
    """Test views taken from one sequence of images.

    Attributes:
        hold_every: every such image (0, k, 2k, ...) is a test view (LLFF's custom: 8).
    """

    hold_every: int = 8

    def check(self) -> None:
        check_int("hold_every", self.hold_every, 2)


@dataclass
class RGBD:
    """An RGB-D sequence for RGB-D mapping.

    Attributes:
        gt_mesh: ground-truth mesh (PLY/OBJ) for the mesh metrics of RGB-D mapping, e.g.
            Replica's ``office0_mesh.ply``; null: a generated scene's own ``mesh.ply``, and no
            mesh metrics for a sequence read from disk.
        frame_store: null keeps every frame as float32; "memory" keeps colour as uint8 and
            depth as uint16 in memory; a folder keeps them there in an unlinked file read per
            batch (long sequences: 2000 frames at 1200 x 680 in 0.35 GB of RSS).
    """

    gt_mesh: str | None = None
    frame_store: str | None = None


@dataclass
class PoseNoise:
    """Perturbed training cameras (BARF-style noise in se(3)), to test pose refinement on. The
    training views then carry their exact poses beside the perturbed ones (``Views.true_poses``);
    test views keep their exact poses. At the defaults nothing changes.

    Attributes:
        pose_noise_deg: every training camera is turned by this angle, degrees in [0, 180),
            about a uniformly random axis through its centre.
        pose_noise_shift: every training camera is moved, in a uniformly random direction, by
            this fraction (>= 0) of its distance to the scene centre (the origin of Blender and
            procedural scenes) or, for LLFF, of the nearest depth bound after the reader's
            rescaling (``1 / llff.BOUND_MARGIN`` = 4/3 scene units).
        pose_noise_seed: seed of the axes and directions (``pose_noise.perturb_poses``).
    """

    pose_noise_deg: float = 0.0
    pose_noise_shift: float = 0.0
    pose_noise_seed: int = 0

    def check(self) -> None:
        check_float("pose_noise_deg", self.pose_noise_deg, 0.0, 180.0)
        check_float("pose_noise_shift", self.pose_noise_shift, 0.0)
        check_int("pose_noise_seed", self.pose_noise_seed, 0)


@dataclass
class Sensor:
    """A generated RGB-D sequence as a real robot records it: noisy and partly lost depth, poses
    from a drifting odometry in a frame of its own. The sequence is rendered from the true poses;
    ``traj.txt`` holds the poses the robot believes and ``traj_true.txt`` the true ones (read
    back as ``Views.true_poses``). At the defaults nothing changes (the same scene folder).

    Attributes:
        depth_noise_a: structured-light depth noise ``σ(z) = a + b (z − z0)²``: a in metres
            (>= 0; a Kinect-class sensor: 0.0012); each pixel's depth gets ``σ(z) ε``, ε normal.
        depth_noise_b: b in metres per square metre (>= 0; Kinect-class: 0.0019).
        depth_noise_z0: z0 in metres (>= 0), the depth of least noise.
        lost_pixels: fraction in [0, 1) of each frame's pixels whose depth is lost (0), in blobs.
        lost_blob_px: size of the blobs, pixels (> 0): the standard deviation of the Gaussian
            that smooths the noise they are cut from (``pose_noise.lost_mask``).
        drift: odometry translation noise, metres per metre travelled (>= 0): each step's motion
            is off by drift x its length in a fresh random direction, accumulated frame to frame
            (a random walk; 0.01 with drift_yaw 0.5 puts the apartments' robots 0.6-4 cm off on
            the mean).
        drift_bias: odometry translation bias, metres per metre travelled (>= 0): each step off by
            drift_bias x its length along one random direction per trajectory (fixed in the
            camera frame), so a straight path of length L ends drift_bias x L off.
        drift_yaw: odometry heading noise, degrees per metre travelled (>= 0), about the
            vertical, a random walk as ``drift``.
        frame_offset_m: each trajectory's frame but the first (robot 0's odometry frame is the
            team's, the ground truth's) is off by a rigid transform: moved by this many metres
            (>= 0) in a random direction ...
        frame_offset_deg: ... and turned by this many degrees in [0, 180) about a random axis
            through its first camera.
        sensor_seed: seed of every draw above (per frame and per trajectory).
    """

    depth_noise_a: float = 0.0
    depth_noise_b: float = 0.0
    depth_noise_z0: float = 0.4
    lost_pixels: float = 0.0
    lost_blob_px: float = 3.0
    drift: float = 0.0
    drift_bias: float = 0.0
    drift_yaw: float = 0.0
    frame_offset_m: float = 0.0
    frame_offset_deg: float = 0.0
    sensor_seed: int = 0

    def check(self) -> None:
        for name in ("depth_noise_a", "depth_noise_b", "depth_noise_z0", "drift", "drift_bias"):
            check_float(name, getattr(self, name), 0.0)
        check_float("drift_yaw", self.drift_yaw, 0.0)
        check_float("frame_offset_m", self.frame_offset_m, 0.0)
        check_float("frame_offset_deg", self.frame_offset_deg, 0.0, 180.0)
        check_float("lost_pixels", self.lost_pixels, 0.0, 1.0)
        if not is_number(self.lost_blob_px) or not 0.0 < self.lost_blob_px < math.inf:
            raise ValueError(f"dataset.lost_blob_px={self.lost_blob_px!r} must be a number > 0")
        check_int("sensor_seed", self.sensor_seed, 0)

    def sensor_settings(self) -> dict:
        """Every sensor setting when one of its errors is on, else {} (an exact sensor): what a
        generated scene's parameters record, so that exact scenes keep their folder names."""
        amplitudes = ("depth_noise_a", "depth_noise_b", "lost_pixels", "drift", "drift_bias")
        amplitudes += ("drift_yaw", "frame_offset_m", "frame_offset_deg")
        if not any(getattr(self, name) for name in amplitudes):
            return {}
        return {f.name: getattr(self, f.name) for f in fields(Sensor)}


def run_checks(cfg: DatasetConfig) -> None:
    """Every ``check`` the schema's classes declare, each once: ``DatasetConfig``'s, then the
    shared bases' in the order the schema lists them (``NearFar``, ``HoldOut``, ...), then the
    reader's own.

    Raises:
        ValueError: the first check that fails, naming the field and value.
    """
    mro = type(cfg).__mro__
    readers = [c for c in reversed(mro) if issubclass(c, DatasetConfig)]
    shared = [c for c in mro if not issubclass(c, DatasetConfig)]
    for cls in readers[:1] + shared + readers[1:]:
        check = vars(cls).get("check")
        if check is not None:
            check(cfg)


def check_int(name: str, value: object, low: int) -> None:
    """Raise ValueError unless ``dataset.<name>`` is an integer (not bool) >= low."""
    if not is_int(value) or value < low:
        raise ValueError(f"dataset.{name}={value!r} must be an integer >= {low}")


def check_float(name: str, value: object, low: float, high: float = math.inf) -> None:
    """Raise ValueError unless ``dataset.<name>`` is a number (not bool) in [low, high)."""
    if not is_number(value) or not low <= value < high:
        span = f"in [{low:g}, {high:g})" if high < math.inf else f">= {low:g} and finite"
        raise ValueError(f"dataset.{name}={value!r} must be a number {span}")


def is_number(value: object) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def is_int(value: object) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)
