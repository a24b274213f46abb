"""Dataset registry and the entry point that turns a ``DatasetConfig`` into views."""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ddnerf.data.blender import load_blender
from ddnerf.data.eyeful import load_eyeful
from ddnerf.data.llff import load_llff
from ddnerf.data.nerfstudio import load_nerfstudio
from ddnerf.data.partition import select_views
from ddnerf.data.procedural import generate_procedural, scene_params
from ddnerf.data.replica import load_replica
from ddnerf.data.room import generate_room, room_params
from ddnerf.data.views import Views

if TYPE_CHECKING:
    from ddnerf.data.config import DatasetConfig


def procedural_root(cfg: DatasetConfig, cache_dir: Path) -> Path:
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


def _procedural_tests(cfg: DatasetConfig) -> int:
    """Test cameras the procedural scene is generated with (8 when all are asked for)."""
    return cfg.test_views or 8


def _generate_procedural(cfg: DatasetConfig, cache_dir: Path) -> Path:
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


def room_root(cfg: DatasetConfig, cache_dir: Path) -> Path:
    """Folder of the generated room: ``cfg.root`` or ``cache_dir/room_s<seed>_<hash>``.

    The hash covers every room parameter (``room.room_params``), so different settings never
    share a folder.
    """
    if cfg.root:
        return Path(cfg.root)
    params = room_params(cfg.scene_seed, cfg.resolution, cfg.frames, cfg.trajectories)
    return _hashed(Path(cache_dir), "room", cfg.scene_seed, params)


def _generate_room(cfg: DatasetConfig, cache_dir: Path) -> Path:
    """Generate (or reuse) the room and return its NICE-SLAM Replica-layout folder."""
    return generate_room(
        room_root(cfg, cache_dir),
        seed=cfg.scene_seed,
        width=cfg.resolution,
        frames=cfg.frames,
        trajectories=cfg.trajectories,
    )


def _read_room(cfg: DatasetConfig, cache_dir: Path) -> tuple[Views, Views]:
    # the room's PNGs are written with its own scale, so dataset.depth_scale does not apply
    folder = _generate_room(cfg, cache_dir)
    return load_replica(folder, cfg.downscale, cfg.hold_every, cfg.near, cfg.far)


def _read_replica(cfg: DatasetConfig, cache_dir: Path) -> tuple[Views, Views]:
    return load_replica(cfg.root, cfg.downscale, cfg.hold_every, cfg.near, cfg.far, cfg.depth_scale)


def _blender_splits(folder: Path, cfg: DatasetConfig) -> tuple[Views, Views]:
    kw = {"downscale": cfg.downscale, "white_background": cfg.white_background}
    kw.update(near=cfg.near, far=cfg.far)
    return load_blender(folder, "train", **kw), load_blender(folder, "test", **kw)


def _read_procedural(cfg: DatasetConfig, cache_dir: Path) -> tuple[Views, Views]:
    return _blender_splits(_generate_procedural(cfg, cache_dir), cfg)


def _read_blender(cfg: DatasetConfig, cache_dir: Path) -> tuple[Views, Views]:
    return _blender_splits(Path(cfg.root), cfg)


def _read_llff(cfg: DatasetConfig, cache_dir: Path) -> tuple[Views, Views]:
    return load_llff(cfg.root, cfg.downscale, cfg.hold_every, cfg.ndc)


def _read_nerfstudio(cfg: DatasetConfig, cache_dir: Path) -> tuple[Views, Views]:
    return load_nerfstudio(
        cfg.root, cfg.downscale, cfg.hold_every, cfg.white_background, cfg.near, cfg.far
    )


def _read_eyeful(cfg: DatasetConfig, cache_dir: Path) -> tuple[Views, Views]:
    return load_eyeful(cfg.root, cfg.images, cfg.downscale, cfg.white_background, cfg.near, cfg.far)


Reader = Callable[["DatasetConfig", Path], tuple[Views, Views]]

DATASETS: dict[str, Reader] = {
    "procedural": _read_procedural,
    "blender": _read_blender,
    "llff": _read_llff,
    "nerfstudio": _read_nerfstudio,
    "eyeful": _read_eyeful,
    "replica": _read_replica,
    "room": _read_room,
}
"""Dataset name -> reader ``(cfg, cache_dir) -> (train split, whole test split)``."""

GENERATED: dict[str, Callable[[DatasetConfig, Path], Path]] = {
    "procedural": _generate_procedural,
    "room": _generate_room,
}
"""Datasets written to disk before they are read (once, by one process)."""


def prepare_scene(cfg: DatasetConfig, cache_dir: Path) -> None:
    """Write a generated scene to ``cache_dir`` if the dataset is generated; else nothing."""
    if cfg.name in GENERATED:
        GENERATED[cfg.name](cfg, Path(cache_dir))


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
    train, test = DATASETS[cfg.name](cfg, Path(cache_dir))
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
