"""Property tests of the dataset readers: a valid tiny scene, one drawn corruption, one read.

Every example writes a fresh scene with the example-based tests' helpers into its own temporary
folder (pytest's ``tmp_path`` is shared by all examples of a test), damages it once and reads it.
Property: the read succeeds and the views are sane (the damage was harmless), or it raises
ValueError or OSError, which the agent turns into one ``ddnerf: error:`` line, with a one-line
message that names the damaged file. Any other exception type is a bug: a traceback for the user.
"""

from __future__ import annotations

import json
import math
import shutil
import tempfile
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from test_data_blender import _make_scene as make_blender
from test_data_eyeful import _make_scene as make_eyeful
from test_data_llff import make_llff
from test_data_nerfstudio import _make_scene as make_nerfstudio

from ddnerf.data.readers.blender import load_blender
from ddnerf.data.readers.eyeful import load_eyeful
from ddnerf.data.readers.llff import load_llff
from ddnerf.data.readers.nerfstudio import load_nerfstudio
from ddnerf.data.views import Views

FAST = settings(
    max_examples=40,
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.too_slow],
)
"""Reproducible in CI (examples drawn from a hash of the test), no example database on disk."""

LLFF_FACTOR = 8  # images_8/ of 6x8 pixels


@dataclass(frozen=True)
class Reader:
    """How to write a valid tiny scene of one layout and read it back.

    Attributes:
        make: writes the scene into the (not yet existing) folder and returns it.
        load: reads the scene; returns every split it reads.
        metadata: the scene's JSON files, relative to its folder.
    """

    make: Callable[[Path], Path]
    load: Callable[[Path], list[Views]]
    metadata: tuple[str, ...]


READERS = {
    "blender": Reader(
        lambda r: make_blender(r, n=3, with_depth=True),
        lambda r: [load_blender(r, "train")],
        ("transforms_train.json",),
    ),
    "llff": Reader(
        lambda r: make_llff(r, n=4, factor=LLFF_FACTOR),
        lambda r: list(load_llff(r, downscale=LLFF_FACTOR)),
        (),
    ),
    "nerfstudio": Reader(make_nerfstudio, lambda r: list(load_nerfstudio(r)), ("transforms.json",)),
    "eyeful": Reader(make_eyeful, lambda r: list(load_eyeful(r)), ("cameras.json", "splits.json")),
}
WITH_JSON = sorted(name for name, reader in READERS.items() if reader.metadata)
IMAGE_SUFFIXES = (".png", ".jpg")

JSON_SCALARS = st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=8)
JSON_VALUES = st.recursive(
    JSON_SCALARS,
    lambda inner: (
        st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner, max_size=3)
    ),
    max_leaves=8,
)
"""Any JSON value: null, bool, int (also beyond float range), float (also nan, ±inf), string,
list, object."""
NUMBERS = st.floats() | st.integers()
"""Numbers as JSON or .npy files can hold them: nan, ±inf, subnormals, huge ints."""


@contextmanager
def scene(reader: str) -> Iterator[Path]:
    """A fresh valid scene of ``reader``'s layout, deleted afterwards."""
    with tempfile.TemporaryDirectory() as tmp:
        yield READERS[reader].make(Path(tmp) / "scene")


def scene_files(root: Path) -> list[str]:
    """The scene's files relative to ``root``, sorted: images, JSON and .npy files alike."""
    return sorted(str(p.relative_to(root)) for p in root.rglob("*") if p.is_file())


def assert_sane(views: Views) -> None:
    """What every consumer of views relies on: finite poses and cameras, images in [0, 1]."""
    assert len(views) >= 1
    assert np.isfinite(views.poses).all(), views.poses
    assert np.isfinite(views.images).all()
    assert 0.0 <= views.images.min() and views.images.max() <= 1.0
    assert math.isfinite(views.focal) and views.focal > 0, views.focal
    if views.intrinsics is not None:
        assert np.isfinite(views.intrinsics).all() and (views.intrinsics[:, :2] > 0).all()
    assert 0.0 <= views.near < views.far < math.inf
    if views.depths is not None:
        assert np.isfinite(views.depths).all() and (views.depths >= 0).all()


def read_or_fail_clearly(reader: str, root: Path, *names: str) -> list[Views] | None:
    """Read the scene: sane views, or a ValueError / OSError of one line naming one of ``names``.

    Returns the views, or None when the read failed as it should.
    """
    try:
        splits = READERS[reader].load(root)
    except (ValueError, OSError) as err:
        message = str(err)
        assert message.splitlines() == [message], f"not one line: {message!r}"
        assert any(n in message for n in names), f"{message!r} names none of {names}"
        return None
    for views in splits:
        assert_sane(views)
    return splits


def damage_bytes(data: st.DataObject, path: Path) -> None:
    """Truncate the file at a drawn offset, replace it by drawn bytes, or splice bytes into it."""
    raw = path.read_bytes()
    kind = data.draw(st.sampled_from(("truncate", "garbage", "splice")), label="damage")
    if kind == "truncate":
        raw = raw[: data.draw(st.integers(0, len(raw) - 1), label="cut at")]
    elif kind == "garbage":
        raw = data.draw(st.binary(max_size=64), label="garbage")
    else:
        start = data.draw(st.integers(0, len(raw) - 1), label="splice at")
        noise = data.draw(st.binary(min_size=1, max_size=16), label="noise")
        raw = raw[:start] + noise + raw[start + len(noise) :]
    path.write_bytes(raw)


@pytest.mark.parametrize("reader", sorted(READERS))
@FAST
@given(data=st.data())
def test_damaged_file_is_named_or_harmless(reader: str, data: st.DataObject) -> None:
    # images, JSON and .npy files alike: truncated, garbage or garbage spliced in
    with scene(reader) as root:
        rel = data.draw(st.sampled_from(scene_files(root)), label="file")
        damage_bytes(data, root / rel)
        read_or_fail_clearly(reader, root, Path(rel).name)


@pytest.mark.parametrize("reader", sorted(READERS))
@FAST
@given(data=st.data())
def test_missing_file_is_named_or_harmless(reader: str, data: st.DataObject) -> None:
    with scene(reader) as root:
        rel = data.draw(st.sampled_from(scene_files(root)), label="deleted")
        (root / rel).unlink()
        names = [Path(rel).name]
        if reader == "llff" and Path(rel).suffix in IMAGE_SUFFIXES:
            # one image fewer than poses: the reader cannot know which one is gone
            names += [f"images_{LLFF_FACTOR}", "poses_bounds.npy"]
        read_or_fail_clearly(reader, root, *names)


def key_paths(node: object, prefix: tuple = ()) -> Iterator[tuple]:
    """Paths to every value of a JSON document (the root too); of a list, only the first two
    entries and the last (a 4x4 matrix gives 9 paths to entries, not 16)."""
    yield prefix
    if isinstance(node, dict):
        for key, value in node.items():
            yield from key_paths(value, (*prefix, key))
    elif isinstance(node, list):
        for i in sorted({0, 1, len(node) - 1} & set(range(len(node)))):
            yield from key_paths(node[i], (*prefix, i))


def strings(node: object) -> list[str]:
    """Every string of a JSON document, keys included (file paths, camera ids, key names)."""
    if isinstance(node, dict):
        return [s for k, v in node.items() for s in (k, *strings(v))]
    if isinstance(node, list):
        return [s for v in node for s in strings(v)]
    return [node] if isinstance(node, str) else []


def mutate(doc: object, path: tuple, value: object, delete: bool) -> object:
    """``doc`` with the value at ``path`` replaced by ``value`` (or its key deleted)."""
    if not path:
        return value
    parent = doc
    for key in path[:-1]:
        parent = parent[key]
    if delete:
        del parent[path[-1]]
    else:
        parent[path[-1]] = value
    return doc


def plausible_values(doc: object) -> st.SearchStrategy:
    """Any JSON value, or a string of the document itself with or without an image suffix
    (another frame's file, another camera's id: wrong in ways random text is not)."""
    known = sorted(set(strings(doc)))
    variants = st.sampled_from(known).flatmap(
        lambda s: st.sampled_from((s, s + ".png", s.rsplit(".", 1)[0], "./" + s))
    )
    return JSON_VALUES | variants if known else JSON_VALUES


@pytest.mark.parametrize("reader", WITH_JSON)
@FAST
@given(data=st.data())
def test_mutated_metadata_is_named_or_harmless(reader: str, data: st.DataObject) -> None:
    with scene(reader) as root:
        name = data.draw(st.sampled_from(READERS[reader].metadata), label="file")
        doc = json.loads((root / name).read_text())
        path = data.draw(st.sampled_from(list(key_paths(doc))), label="key path")
        delete = bool(path) and data.draw(st.booleans(), label="delete")
        value = None if delete else data.draw(plausible_values(doc), label="value")
        (root / name).write_text(json.dumps(mutate(doc, path, value, delete)))
        read_or_fail_clearly(reader, root, name)


MATRICES = {
    "blender": [("transforms_train.json", ("frames", i, "transform_matrix")) for i in (0, 2)],
    "nerfstudio": [("transforms.json", ("frames", i, "transform_matrix")) for i in (0, 5)],
    "eyeful": [("cameras.json", ("KRT", i, key)) for i in (0, 4) for key in ("K", "T")],
}
"""(file, key path) of matrices worth breaking: of the first and last frame or split camera."""


@st.composite
def bad_matrices(draw: st.DrawFn, matrix: list[list[float]]) -> object:
    """A drawn replacement for ``matrix``: another shape, ragged rows, one entry non-finite,
    huge, tiny or not a number, or every entry scaled by a drawn factor."""
    kind = draw(st.sampled_from(("shape", "ragged", "entry", "scale")))
    if kind == "shape":
        shape = draw(hnp.array_shapes(min_dims=0, max_dims=3, min_side=0, max_side=5))
        return draw(hnp.arrays(np.float64, shape, elements=st.floats(-10, 10))).tolist()
    if kind == "ragged":
        return draw(st.lists(st.lists(st.floats(-10, 10), max_size=5), min_size=1, max_size=5))
    out = [list(row) for row in matrix]
    if kind == "scale":
        factor = draw(st.floats(allow_nan=False))
        return [[factor * x for x in row] for row in out]
    i = draw(st.integers(0, len(out) - 1))
    j = draw(st.integers(0, len(out[i]) - 1))
    out[i][j] = draw(NUMBERS | JSON_VALUES)
    return out


@pytest.mark.parametrize("reader", sorted(MATRICES))
@FAST
@given(data=st.data())
def test_bad_matrix_is_named_or_harmless(reader: str, data: st.DataObject) -> None:
    with scene(reader) as root:
        name, path = data.draw(st.sampled_from(MATRICES[reader]), label="matrix")
        doc = json.loads((root / name).read_text())
        old = doc
        for key in path:
            old = old[key]
        value = data.draw(bad_matrices(old), label="value")
        (root / name).write_text(json.dumps(mutate(doc, path, value, delete=False)))
        read_or_fail_clearly(reader, root, name)


def _edit(root: Path, name: str, edit: Callable[[dict], object]) -> None:
    doc = json.loads((root / name).read_text())
    edit(doc)
    (root / name).write_text(json.dumps(doc))


EMPTY = {
    "blender no frames": ("blender", "transforms_train.json", lambda m: m.update(frames=[])),
    "nerfstudio no frames": ("nerfstudio", "transforms.json", lambda m: m.update(frames=[])),
    "nerfstudio empty train list": (
        "nerfstudio",
        "transforms.json",
        lambda m: m.update(train_filenames=[], test_filenames=["images/frame_0.png"]),
    ),
    "nerfstudio empty test list": (
        "nerfstudio",
        "transforms.json",
        lambda m: m.update(train_filenames=["images/frame_0.png"], val_filenames=[]),
    ),
    "nerfstudio one frame": (
        "nerfstudio",
        "transforms.json",
        lambda m: m.update(frames=m["frames"][:1]),
    ),
    "eyeful no cameras": ("eyeful", "cameras.json", lambda m: m.update(KRT=[])),
    "eyeful empty train split": ("eyeful", "splits.json", lambda m: m.update(train=[])),
    "eyeful empty test split": ("eyeful", "splits.json", lambda m: m.update(test=[])),
}


@pytest.mark.parametrize("case", sorted(EMPTY))
def test_empty_frame_lists_and_splits_are_named(case: str) -> None:
    reader, name, edit = EMPTY[case]
    with scene(reader) as root:
        _edit(root, name, edit)
        assert read_or_fail_clearly(reader, root, name) is None


@pytest.mark.parametrize("rows", [0, 1])
def test_llff_too_few_poses_for_a_training_view_are_named(rows: int) -> None:
    with scene("llff") as root:
        arr = np.load(root / "poses_bounds.npy")
        np.save(root / "poses_bounds.npy", arr[:rows])
        for extra in sorted((root / f"images_{LLFF_FACTOR}").iterdir())[rows:]:
            extra.unlink()  # as many images as poses: only the pose count is wrong
        assert read_or_fail_clearly("llff", root, "poses_bounds.npy") is None


ARRAY_DTYPES = st.sampled_from([np.float64, np.float32, np.int64, np.bool_, np.dtype("<U4")])


def bad_arrays() -> st.SearchStrategy[np.ndarray]:
    """Arrays of a drawn shape (0-d to 3-d) and dtype (strings too) with any entries."""
    shapes = hnp.array_shapes(min_dims=0, max_dims=3, min_side=0, max_side=20)
    return hnp.arrays(ARRAY_DTYPES, shapes)


@FAST
@given(data=st.data())
def test_llff_bad_poses_bounds_are_named(data: st.DataObject) -> None:
    with scene("llff") as root:
        path = root / "poses_bounds.npy"
        arr = np.load(path)
        kind = data.draw(
            st.sampled_from(("array", "rows", "entry", "bounds", "extra image")), label="damage"
        )
        if kind == "array":
            arr = data.draw(bad_arrays(), label="array")
        elif kind == "rows":
            arr = arr[data.draw(st.lists(st.integers(0, len(arr) - 1), max_size=9), label="rows")]
        elif kind == "entry":
            i, j = data.draw(
                st.tuples(st.integers(0, len(arr) - 1), st.integers(0, 16)), label="row, column"
            )
            arr[i, j] = data.draw(st.floats(), label="value")
        elif kind == "bounds":
            i = data.draw(st.integers(0, len(arr) - 1), label="row")
            arr[i, 15:] = data.draw(st.tuples(st.floats(), st.floats()), label="near, far")
        else:
            folder = root / f"images_{LLFF_FACTOR}"
            shutil.copy(folder / "img000.png", folder / "img999.png")
        np.save(path, arr)
        read_or_fail_clearly("llff", root, "poses_bounds.npy")


@FAST
@given(data=st.data())
def test_blender_bad_depth_map_is_named(data: st.DataObject) -> None:
    with scene("blender") as root:
        path = root / "train" / "r_1_depth.npy"
        depth = np.load(path)
        if data.draw(st.booleans(), label="whole array"):
            depth = data.draw(bad_arrays(), label="depth")
        else:
            i, j = data.draw(st.tuples(st.integers(0, 7), st.integers(0, 7)), label="pixel")
            depth[i, j] = data.draw(st.floats(width=32), label="value")
        np.save(path, depth)
        read_or_fail_clearly("blender", root, "r_1_depth.npy")
