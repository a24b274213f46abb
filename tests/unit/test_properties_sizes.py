"""Property test: every reader refuses an impossible image size in one line, or reads it right.

For every reader a scene is written (or generated) at a drawn image size and read at a drawn
downscale factor, from 1 to far beyond any image. Property: when the factor leaves at least one
pixel on each side, the read succeeds and every image is ``(H // d, W // d)``; otherwise it
raises DatasetError with one line that names a file or folder of the scene and the factor (never
a traceback from cv2 or numpy). LLFF's factor is relative to full resolution: ``images_k/``
with k dividing it is shrunk by d / k more.
"""

from __future__ import annotations

import json
import tempfile
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_data_eyeful import _make_scene as make_eyeful
from test_data_llff import _cameras, _llff_row
from test_data_nerfstudio import _make_scene as make_nerfstudio
from test_replica import make_replica

from ddnerf.data import DatasetError, ProceduralConfig, RoomConfig, load_dataset, load_replica
from ddnerf.data.readers.blender import load_blender
from ddnerf.data.readers.eyeful import load_eyeful
from ddnerf.data.readers.llff import load_llff
from ddnerf.data.readers.nerfstudio import load_nerfstudio

FEW = settings(
    max_examples=12,
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)
SIDES = st.integers(1, 24)
FACTORS = st.integers(1, 30) | st.sampled_from([100_000, 2**31, 10**18])
"""Small factors around the image sizes, and the absurd ones a new user types."""


def expect(read, root: Path, factor: int, h: int, w: int, allowed: bool) -> None:
    """The property, for a scene of h x w images read at ``factor`` (``allowed``: it fits)."""
    try:
        splits = read()
    except DatasetError as err:
        message = str(err)
        assert not allowed, message
        assert message.splitlines() == [message], message
        assert str(root) in message and f"downscale {factor}" in message, message
        return
    assert allowed, f"downscale {factor} of a {h}x{w} image was accepted"
    for views in splits:
        assert views.images.shape[1:3] == (h // factor, w // factor)


def png(path: Path, h: int, w: int, channels: int = 4) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), np.full((h, w, channels), 200, np.uint8))


def blender_scene(root: Path, h: int, w: int) -> Path:
    frames = []
    for i in range(2):
        png(root / "train" / f"r_{i}.png", h, w)
        pose = np.eye(4)
        pose[:3, 3] = (i, 0.0, 4.0)
        frames.append({"file_path": f"./train/r_{i}", "transform_matrix": pose.tolist()})
    meta = {"camera_angle_x": 0.7, "frames": frames}
    (root / "transforms_train.json").write_text(json.dumps(meta))
    return root


@FEW
@given(h=SIDES, w=SIDES, factor=FACTORS)
def test_blender(h, w, factor):
    with tempfile.TemporaryDirectory() as tmp:
        root = blender_scene(Path(tmp), h, w)
        read = lambda: [load_blender(root, "train", downscale=factor)]  # noqa: E731
        expect(read, root, factor, h, w, factor <= min(h, w))


@FEW
@given(h=SIDES, w=SIDES, folder=st.sampled_from([1, 2, 4]), factor=FACTORS)
def test_llff(h, w, folder, factor):
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        np.save(root / "poses_bounds.npy", np.stack([_llff_row(c, 2.0, 20.0) for c in _cameras(3)]))
        for i in range(3):
            png(root / ("images" if folder == 1 else f"images_{folder}") / f"{i}.png", h, w, 3)
        read = lambda: list(load_llff(root, downscale=factor, hold_every=2))  # noqa: E731
        extra = factor // folder
        fits = factor % folder == 0 and extra <= min(h, w)
        if factor % folder:  # no folder to start from: refused, naming the root
            with pytest.raises(DatasetError, match=f"no image folder for downscale {factor} "):
                read()
            return
        try:
            splits = read()
        except DatasetError as err:
            assert not fits and str(root) in str(err) and f"downscale {factor} " in str(err)
            assert "\n" not in str(err)
            return
        assert fits
        for views in splits:
            assert views.images.shape[1:3] == (h // extra, w // extra)


FIXED = {  # readers whose scene helpers write one image size: only the factor is drawn
    "nerfstudio": (make_nerfstudio, lambda r, d: list(load_nerfstudio(r, downscale=d))),
    "eyeful": (make_eyeful, lambda r, d: list(load_eyeful(r, downscale=d))),
    "replica": (make_replica, lambda r, d: list(load_replica(r, downscale=d, hold_every=2))),
}


@pytest.mark.parametrize("reader", sorted(FIXED))
@FEW
@given(factor=FACTORS)
def test_readers_of_fixed_size_scenes(reader, factor):
    make, load = FIXED[reader]
    with tempfile.TemporaryDirectory() as tmp:
        root = make(Path(tmp) / "scene")
        h, w = load(root, 1)[0].images.shape[1:3]  # the size of the images it reads
        expect(lambda: load(root, factor), root, factor, h, w, factor <= min(h, w))


@pytest.fixture(scope="module")
def cache(tmp_path_factory) -> Path:
    """Generated scenes, shared by the examples (each size is generated once)."""
    return tmp_path_factory.mktemp("generated")


@FEW
@given(side=st.sampled_from([8, 11, 16]), factor=FACTORS)
def test_procedural(cache, side, factor):
    cfg = ProceduralConfig(resolution=side, downscale=factor, train_views=2, test_views=1)
    expect(lambda: load_dataset(cfg, cache), cache, factor, side, side, factor <= side)


@FEW
@given(width=st.sampled_from([16, 21]), factor=FACTORS)
def test_room(cache, width, factor):
    cfg = RoomConfig(
        resolution=width, downscale=factor, frames=2, trajectories=1, test_views=1
    )
    height = int(0.75 * width + 0.5)
    expect(lambda: load_dataset(cfg, cache), cache, factor, height, width, factor <= height)
