"""Configuration schema of the dataset component (Hydra group ``dataset``)."""

from dataclasses import dataclass

from ddnerf.data.load import DATASETS
from ddnerf.data.partition import PARTITIONS


@dataclass
class DatasetConfig:
    """Which scene to load, at what resolution, and how to split its views.

    Attributes:
        name: dataset kind, a key of ``DATASETS``: "procedural" (built-in scene generated
            from ``scene_seed``, the default so a first run needs no download) or
            "blender" (NeRF-synthetic layout at ``root``).
        root: scene folder for "blender" (required). For "procedural", the folder to
            generate into; None generates into ``<cache_dir>/procedural_<hash>``.
        downscale: integer factor >= 1; images are shrunk with area averaging and the
            focal length divided accordingly (2 turns lego's 200x200 into 100x100).
        partition: how training views are split among agents: "interleave",
            "contiguous" (trajectory order) or "spatial" (one azimuth sector each).
        num_views: use only this many training views, chosen by farthest-point
            sampling of camera centres (sparse-view runs); None keeps all.
        test_views: number of evenly spaced test-split views used for evaluation;
            8 on lego gives r_0, r_25, ..., r_175.
        white_background: composite RGBA images on white (NeRF-synthetic convention)
            rather than black.
        near: near bound of ray sampling, scene units (cameras of both built-in and
            Blender scenes sit at radius ~4 around an object of radius ~1.3).
        far: far bound of ray sampling, scene units, > near.
        resolution: procedural image side in pixels (>= 8); 64 keeps CPU runs fast.
        train_views: number of procedural training cameras (>= 1).
        scene_seed: seed of the procedural scene and its training cameras.
    """

    name: str = "procedural"
    root: str | None = None
    downscale: int = 1
    partition: str = "spatial"
    num_views: int | None = None
    test_views: int = 8
    white_background: bool = True
    near: float = 2.0
    far: float = 6.0
    resolution: int = 64
    train_views: int = 36
    scene_seed: int = 0

    def __post_init__(self) -> None:
        if self.name not in DATASETS:
            raise ValueError(
                f"dataset.name={self.name!r} is not a known dataset; valid: {sorted(DATASETS)}"
            )
        if self.name == "blender" and not self.root:
            raise ValueError(
                "dataset.root is not set: dataset=blender needs dataset.root=PATH (its folder)"
            )
        if self.partition not in PARTITIONS:
            raise ValueError(
                f"dataset.partition={self.partition!r} is not valid; valid: {sorted(PARTITIONS)}"
            )
        minimum = {"downscale": 1, "test_views": 1, "resolution": 8, "train_views": 1}
        for field, low in minimum.items():
            value = getattr(self, field)
            if not isinstance(value, int) or isinstance(value, bool) or value < low:
                raise ValueError(f"dataset.{field}={value!r} must be an integer >= {low}")
        if self.num_views is not None and (
            not isinstance(self.num_views, int) or self.num_views < 1
        ):
            raise ValueError(
                f"dataset.num_views={self.num_views!r} must be None or an integer >= 1"
            )
        if not 0.0 < self.near < self.far:
            raise ValueError(
                f"dataset.near={self.near!r}, dataset.far={self.far!r}: need 0 < near < far"
            )
