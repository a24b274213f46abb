"""Dataset registry and the entry point that turns a ``DatasetConfig`` into views."""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ddnerf.data.blender import load_blender
from ddnerf.data.partition import select_views
from ddnerf.data.procedural import generate_procedural, scene_params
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
        cfg.scene_seed, cfg.resolution, cfg.train_views, cfg.test_views, cfg.near, cfg.far
    )
    digest = hashlib.sha1(json.dumps(params, sort_keys=True).encode()).hexdigest()[:10]
    return Path(cache_dir) / f"procedural_s{cfg.scene_seed}_{digest}"


def _scene_folder_procedural(cfg: DatasetConfig, cache_dir: Path) -> Path:
    """Generate (or reuse) the procedural scene and return its Blender-layout folder."""
    return generate_procedural(
        procedural_root(cfg, cache_dir),
        seed=cfg.scene_seed,
        resolution=cfg.resolution,
        train_views=cfg.train_views,
        test_views=cfg.test_views,
        near=cfg.near,
        far=cfg.far,
    )


def _scene_folder_blender(cfg: DatasetConfig, cache_dir: Path) -> Path:
    """The user's Blender-layout scene folder."""
    return Path(cfg.root)


DATASETS: dict[str, Callable[[DatasetConfig, Path], Path]] = {
    "procedural": _scene_folder_procedural,
    "blender": _scene_folder_blender,
}
"""Dataset name -> function ``(cfg, cache_dir) -> folder`` in the Blender layout."""


def prepare_scene(cfg: DatasetConfig, cache_dir: Path) -> Path:
    """The scene's Blender-layout folder, generated first if it is the procedural scene."""
    return DATASETS[cfg.name](cfg, Path(cache_dir))


def evenly_spaced(n_total: int, count: int) -> np.ndarray:
    """``count`` indices ``⌊i N / count + ½⌋``, i = 0..count-1 (lego, 8 of 200: 0, 25, ..., 175)."""
    if not 1 <= count <= n_total:
        raise ValueError(f"test_views={count} must be in [1, {n_total}] (views in the test split)")
    return np.floor(np.arange(count) * n_total / count + 0.5).astype(np.int64)


def load_dataset(cfg: DatasetConfig, cache_dir: Path) -> tuple[Views, Views]:
    """Load (train, test) views as configured.

    Train is the train split, reduced to ``cfg.num_views`` by ``select_views`` when set.
    Test is ``cfg.test_views`` evenly spaced views of the test split (``evenly_spaced``).

    Args:
        cfg: dataset configuration.
        cache_dir: folder for generated data (the procedural scene); created if needed.

    Raises:
        DatasetError: the scene on disk is missing or malformed.
        ValueError: more views requested than the split holds.
    """
    folder = prepare_scene(cfg, cache_dir)
    kw = {"downscale": cfg.downscale, "white_background": cfg.white_background}
    kw.update(near=cfg.near, far=cfg.far)
    train = load_blender(folder, "train", **kw)
    if cfg.num_views is not None:
        train = train.subset(select_views(train.poses, cfg.num_views))
    test = load_blender(folder, "test", **kw)
    return train, test.subset(evenly_spaced(len(test), cfg.test_views))
