"""Blender-layout reader on a tiny hand-made scene, and on the real lego when present."""

import json
import math
import os
from pathlib import Path

import cv2
import numpy as np
import pytest

from ddnerf.data import DatasetError, load_blender

# camera_angle_x with tan(angle / 2) = 1/2, so focal = 0.5 * W / 0.5 = W.
ANGLE = 2.0 * math.atan(0.5)
BACKGROUND = (10, 20, 30, 255)


def _write_png(path: Path, rgba: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), cv2.cvtColor(rgba, cv2.COLOR_RGBA2BGRA))


def _frame0() -> np.ndarray:
    """8x8 RGBA with three hand-made regions (see the tests for the expected values)."""
    img = np.zeros((8, 8, 4), np.uint8)
    img[:] = BACKGROUND
    img[0, 0] = (255, 0, 0, 128)  # half-transparent red
    img[2:4, 2:4] = 0
    img[2:4, 2:4, 3] = 255
    img[2:4, 2:4, 0] = [[0, 64], [128, 255]]  # opaque reds, block mean 447/1020
    img[4:6, 4:6] = (0, 0, 0, 255)
    img[4, 5] = (255, 255, 255, 0)  # transparent pixel carrying white RGB
    return img


def _make_scene(root: Path, n: int = 3, with_depth: bool = False) -> Path:
    frames = []
    for i in range(n):
        img = _frame0() if i == 0 else np.full((8, 8, 4), (40 * i, 0, 0, 255), np.uint8)
        _write_png(root / "train" / f"r_{i}.png", img)
        pose = np.eye(4)
        pose[:3, 3] = (i, 2 * i, 4.0)
        frame = {"file_path": f"./train/r_{i}", "transform_matrix": pose.tolist()}
        if with_depth:
            depth = np.zeros((8, 8), np.float32)
            depth[0:2, 0:2] = [[2.0, 0.0], [4.0, 0.0]]
            depth[2:4, 2:4] = 5.0 + i
            np.save(root / "train" / f"r_{i}_depth.npy", depth)
            frame["depth_file_path"] = f"./train/r_{i}_depth.npy"
        frames.append(frame)
    meta = {"camera_angle_x": ANGLE, "frames": frames}
    (root / "transforms_train.json").write_text(json.dumps(meta))
    return root


def test_counts_shapes_poses_and_focal(tmp_path):
    views = load_blender(_make_scene(tmp_path), "train")
    assert len(views) == 3 and views.names == ["r_0", "r_1", "r_2"]
    assert views.images.shape == (3, 8, 8, 3) and views.images.dtype == np.float32
    assert (views.height, views.width) == (8, 8)
    assert views.focal == pytest.approx(8.0)  # 0.5 * 8 / tan(atan(0.5))
    np.testing.assert_allclose(views.poses[2, :3, 3], [2.0, 4.0, 4.0])
    assert (views.near, views.far) == (2.0, 6.0)
    assert views.depths is None
    np.testing.assert_allclose(views.images[0, 7, 7], np.array([10, 20, 30]) / 255, atol=1e-6)
    np.testing.assert_allclose(views.images[1, 3, 3], [40 / 255, 0, 0], atol=1e-6)


def test_white_and_black_compositing_of_half_transparent_pixel(tmp_path):
    root = _make_scene(tmp_path)
    a = 128 / 255
    # white: rgb * a + (1 - a) = (a + 1 - a, 1 - a, 1 - a) = (1, 127/255, 127/255)
    white = load_blender(root, "train").images[0, 0, 0]
    np.testing.assert_allclose(white, [1.0, 127 / 255, 127 / 255], atol=1e-6)
    black = load_blender(root, "train", white_background=False).images[0, 0, 0]
    np.testing.assert_allclose(black, [a, 0.0, 0.0], atol=1e-6)


def test_downscale_two_averages_composited_blocks(tmp_path):
    views = load_blender(_make_scene(tmp_path), "train", downscale=2)
    assert views.images.shape == (3, 4, 4, 3)
    assert views.focal == pytest.approx(4.0)
    # block rows/cols 2-3: reds 0, 64, 128, 255 -> (0 + 64 + 128 + 255) / 4 / 255
    np.testing.assert_allclose(views.images[0, 1, 1], [447 / 1020, 0, 0], atol=1e-6)
    # block rows/cols 4-5: three opaque black pixels + one transparent one -> white 0.25.
    # (Averaging straight RGBA first would give 0.25 * 0.75 + 0.25 = 0.4375.)
    np.testing.assert_allclose(views.images[0, 2, 2], [0.25, 0.25, 0.25], atol=1e-6)


def test_depth_files_are_read_and_downscaled_over_hit_pixels(tmp_path):
    root = _make_scene(tmp_path, with_depth=True)
    full = load_blender(root, "train")
    assert full.depths.shape == (3, 8, 8)
    assert full.depths[2, 3, 3] == 7.0
    half = load_blender(root, "train", downscale=2)
    assert half.depths.shape == (3, 4, 4)
    assert half.depths[0, 0, 0] == pytest.approx(3.0)  # mean of the hits 2 and 4
    assert half.depths[0, 3, 3] == 0.0  # no hit in the block: background
    assert half.depths[1, 1, 1] == pytest.approx(6.0)


def test_subset_keeps_order_and_fields(tmp_path):
    views = load_blender(_make_scene(tmp_path, with_depth=True), "train")
    sub = views.subset([2, 0])
    assert sub.names == ["r_2", "r_0"]
    np.testing.assert_array_equal(sub.images[1], views.images[0])
    np.testing.assert_array_equal(sub.depths[0], views.depths[2])
    assert sub.focal == views.focal


def _edit_meta(root: Path, edit) -> None:
    path = root / "transforms_train.json"
    meta = json.loads(path.read_text())
    edit(meta)
    path.write_text(json.dumps(meta))


def _truncate(path: Path) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])


BAD_CASES = {
    "missing_key": (lambda r: _edit_meta(r, lambda m: m.pop("camera_angle_x")), "camera_angle_x"),
    "frame_key": (
        lambda r: _edit_meta(r, lambda m: m["frames"][1].pop("transform_matrix")),
        "transform_matrix",
    ),
    "bad_json": (lambda r: (r / "transforms_train.json").write_text("{not json"), "transforms"),
    "missing_image": (lambda r: (r / "train" / "r_1.png").unlink(), "r_1.png"),
    "garbage_image": (lambda r: (r / "train" / "r_2.png").write_bytes(b"not a png"), "r_2.png"),
    "truncated_image": (lambda r: _truncate(r / "train" / "r_1.png"), "r_1.png"),
    "size_mismatch": (
        lambda r: _write_png(r / "train" / "r_2.png", np.zeros((6, 8, 4), np.uint8)),
        "r_2.png",
    ),
    "missing_depth": (lambda r: (r / "train" / "r_1_depth.npy").unlink(), "r_1_depth.npy"),
}


@pytest.mark.parametrize("case", sorted(BAD_CASES))
def test_bad_inputs_raise_dataset_error_naming_the_file(tmp_path, case):
    root = _make_scene(tmp_path, with_depth=True)
    damage, expected = BAD_CASES[case]
    damage(root)
    with pytest.raises(DatasetError, match=expected) as info:
        load_blender(root, "train")
    message = str(info.value)
    assert "\n" not in message
    if case in ("missing_key", "frame_key", "bad_json"):
        assert "transforms_train.json" in message


def test_missing_root_split_and_too_large_downscale(tmp_path):
    with pytest.raises(DatasetError, match="nowhere"):
        load_blender(tmp_path / "nowhere", "train")
    root = _make_scene(tmp_path)
    with pytest.raises(DatasetError, match="transforms_val.json"):
        load_blender(root, "val")
    with pytest.raises(DatasetError, match="r_0.png"):
        load_blender(root, "train", downscale=16)
    assert issubclass(DatasetError, ValueError)


def _lego_root() -> Path:
    default = Path(__file__).resolve().parents[3] / "shared" / "data"
    root = Path(os.environ.get("DDNERF_DATA", default)) / "nerf_synthetic" / "lego"
    if not (root / "transforms_train.json").is_file():
        pytest.skip(f"lego not found at {root} (set DDNERF_DATA)")
    return root


def test_real_lego_counts_resolution_and_focal():
    root = _lego_root()
    train = load_blender(root, "train")
    assert len(train) == 100 and train.images.shape == (100, 200, 200, 3)
    assert train.focal == pytest.approx(0.5 * 200 / math.tan(0.5 * 0.6911112070083618))
    assert train.focal == pytest.approx(277.778, abs=0.001)
    # white background: the corner pixel of r_0 is empty space.
    np.testing.assert_allclose(train.images[0, 0, 0], [1.0, 1.0, 1.0], atol=1e-6)
    val = load_blender(root, "val", downscale=2)
    assert len(val) == 100 and val.images.shape[1:3] == (100, 100)
    assert val.focal == pytest.approx(277.778 / 2, abs=0.001)
    test = load_blender(root, "test", downscale=2)
    assert len(test) == 200 and test.names[25] == "r_25"
