"""Configuration schema of the dataset component (Hydra group ``dataset``)."""

import math
from dataclasses import dataclass

from ddnerf.data.load import DATASETS, GENERATED
from ddnerf.data.partition import PARTITIONS


@dataclass
class DatasetConfig:
    """Which scene to load, at what resolution, and how to split its views.

    Attributes:
        name: dataset kind, a key of ``DATASETS``: "procedural" (built-in scene generated
            from ``scene_seed``, the default so a first run needs no download), "blender"
            (NeRF-synthetic layout at ``root``), "llff" (forward-facing LLFF scene),
            "nerfstudio" (nerfstudio / instant-ngp ``transforms.json``), "eyeful"
            (VR-NeRF Eyeful Tower ``cameras.json`` + ``splits.json``), "replica" (RGB-D
            sequence in NICE-SLAM's Replica or Apartment layout, ``data/replica.py``) or
            "room" (built-in three-zone room with one trajectory per agent, generated from
            ``scene_seed`` in the Replica layout, ``data/room.py``).
        root: scene folder (required except for "procedural" and "room"). For those, the
            folder to generate into; None generates into ``<cache_dir>/procedural_<hash>``
            (``<cache_dir>/room_s<seed>_<hash>``).
        downscale: integer factor >= 1; images are shrunk with area averaging and the
            focal length divided accordingly (2 turns lego's 200x200 into 100x100). For
            "llff" it is relative to full resolution and picks ``images_{downscale}/``; for
            "replica" and "room" depth keeps the pixel nearest each block's centre.
        partition: how training views are split among agents: "interleave",
            "contiguous" (trajectory order) or "spatial" (one azimuth sector each).
        num_views: use only this many training views, chosen by farthest-point
            sampling of camera centres (sparse-view runs, ``partition.select_views``), then
            split among agents without overlap; None keeps all.
        test_views: number of evenly spaced test-split views used for evaluation;
            8 on lego gives r_0, r_25, ..., r_175; None uses the whole test split.
        hold_every: "llff", "replica", "room", and "nerfstudio" without split lists: every
            such image (0, k, 2k, ...) is a test view (LLFF custom: 8). For "room", a
            ``frames`` divisible by it leaves every trajectory the same number of training
            views, so a "contiguous" partition gives each agent exactly its trajectory.
        ndc: "llff": sample rays in normalised device coordinates (forward-facing scenes).
        images: "eyeful": image folder under root, e.g. "images-jpeg-2k"; None picks the
            smallest JPEG folder present (see ``eyeful.IMAGE_FOLDERS``).
        white_background: composite RGBA images on white (NeRF-synthetic convention)
            rather than black.
        near: near bound of ray sampling, scene units (cameras of both built-in and
            Blender scenes sit at radius ~4 around an object of radius ~1.3). "llff"
            ignores near/far: its bounds come from poses_bounds.npy (or NDC's 0 and 1).
        far: far bound of ray sampling, scene units, > near and finite.
        resolution: procedural image side in pixels (>= 8); 64 keeps CPU runs fast. For
            "room", the image width (>= 16; height 0.75 x width).
        train_views: number of procedural training cameras (>= 1).
        scene_seed: seed of the procedural scene and its training cameras, or of the room's
            furniture, colours and trajectory phases.
        depth_scale: "replica": PNG depth units per metre (> 0); None takes ``scale`` from
            ``cam_params.json``, else the layout's default (Replica 6553.5, Apartment 1000).
        frames: "room": frames per trajectory (>= 2); 40 at 80x60 generates in seconds.
        trajectories: "room": number of trajectories, 1..3, trajectory a exploring zone a
            (left, middle, right); one per agent with the "contiguous" partition.
        gt_mesh: ground-truth mesh (PLY/OBJ) for the mesh metrics of RGB-D mapping, e.g.
            Replica's ``office0_mesh.ply``; "room" uses its own ``mesh.ply`` when null.
    """

    name: str = "procedural"
    root: str | None = None
    downscale: int = 1
    partition: str = "spatial"
    num_views: int | None = None
    test_views: int | None = 8
    hold_every: int = 8
    ndc: bool = True
    images: str | None = None
    white_background: bool = True
    near: float = 2.0
    far: float = 6.0
    resolution: int = 64
    train_views: int = 36
    scene_seed: int = 0
    depth_scale: float | None = None
    frames: int = 40
    trajectories: int = 3
    gt_mesh: str | None = None

    def __post_init__(self) -> None:
        if self.name not in DATASETS:
            raise ValueError(
                f"dataset.name={self.name!r} is not a known dataset; valid: {sorted(DATASETS)}"
            )
        if self.name not in GENERATED and not self.root:
            raise ValueError(
                f"dataset.root is not set: dataset={self.name} needs dataset.root=PATH (its folder)"
            )
        if self.partition not in PARTITIONS:
            raise ValueError(
                f"dataset.partition={self.partition!r} is not valid; valid: {sorted(PARTITIONS)}"
            )
        minimum = {"downscale": 1, "resolution": 8, "train_views": 1, "hold_every": 2}
        minimum.update(frames=2, trajectories=1)
        for field, low in minimum.items():
            value = getattr(self, field)
            if not _is_int(value) or value < low:
                raise ValueError(f"dataset.{field}={value!r} must be an integer >= {low}")
        if self.trajectories > 3:
            raise ValueError(
                f"dataset.trajectories={self.trajectories!r} must be 1, 2 or 3 (one per room zone)"
            )
        if self.name == "room" and self.resolution < 16:
            raise ValueError(
                f"dataset.resolution={self.resolution!r} must be >= 16 for dataset=room "
                "(the image width)"
            )
        scale = self.depth_scale
        if scale is not None and (isinstance(scale, bool) or not 0.0 < scale < math.inf):
            raise ValueError(f"dataset.depth_scale={scale!r} must be null or a finite number > 0")
        for field in ("num_views", "test_views"):
            value = getattr(self, field)
            if value is not None and (not _is_int(value) or value < 1):
                raise ValueError(f"dataset.{field}={value!r} must be null or an integer >= 1")
        if not 0.0 < self.near < self.far < math.inf:
            raise ValueError(
                f"dataset.near={self.near!r}, dataset.far={self.far!r}: need 0 < near < far < inf"
            )


def _is_int(value: object) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)
