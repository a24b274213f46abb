"""The dataset readers' registry, and the entry point that turns a dataset config into views.

A reader is a module holding its schema (a ``DatasetConfig`` subclass with a docstring per
field) and ``read(cfg, cache_dir) -> (train, test)``, plus ``generate(cfg, cache_dir)`` for a
scene it writes first; one ``DATASETS`` entry makes it a ``dataset=<name>`` choice and one
``conf/dataset/<name>.yaml`` its preset (docs/data.md, "Adding a reader").
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ddnerf.data.config import DatasetConfig
from ddnerf.data.partition import select_views
from ddnerf.data.readers import blender, eyeful, llff, nerfstudio, replica
from ddnerf.data.ros import bag
from ddnerf.data.scenes import apartment, procedural, room
from ddnerf.data.views import Views


@dataclass(frozen=True)
class DatasetKind:
    """One reader: its settings' schema, the function ``(cfg, cache_dir) -> (train split, whole
    test split)``, and for generated scenes the function that writes the scene first (once, by
    one process per machine) and returns its folder."""

    config: type[DatasetConfig]
    read: Callable[..., tuple[Views, Views]]
    generate: Callable[..., Path] | None = None


DATASETS: dict[str, DatasetKind] = {
    "procedural": DatasetKind(procedural.ProceduralConfig, procedural.read, procedural.generate),
    "blender": DatasetKind(blender.BlenderConfig, blender.read),
    "llff": DatasetKind(llff.LLFFConfig, llff.read),
    "nerfstudio": DatasetKind(nerfstudio.NerfstudioConfig, nerfstudio.read),
    "eyeful": DatasetKind(eyeful.EyefulConfig, eyeful.read),
    "replica": DatasetKind(replica.ReplicaConfig, replica.read),
    "room": DatasetKind(room.RoomConfig, room.read, room.generate),
    "apartment": DatasetKind(apartment.ApartmentConfig, apartment.read, apartment.generate),
    "rosbag": DatasetKind(bag.RosbagConfig, bag.read),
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
