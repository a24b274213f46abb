"""nerfstudio / instant-ngp reader on tiny scenes written into tmp_path."""

import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from ddnerf.data import DatasetError, NerfstudioConfig, load_dataset
from ddnerf.data.rays import view_rays
from ddnerf.data.readers.nerfstudio import load_nerfstudio

W, H = 8, 6
GLOBAL = {"fl_x": 7.0, "fl_y": 6.5, "cx": 4.25, "cy": 2.75, "w": W, "h": H}
# Per-frame keys. Frame 4's intrinsics are for a 16x12 image; its file is 8x6, so they halve.
# Keys override one by one, as in nerfstudio: frame 4 must restate cx, cy for its size too.
OVERRIDES = {
    2: {"fl_x": 9.0, "cx": 3.5},
    4: {"w": 16, "h": 12, "fl_x": 15.0, "fl_y": 13.0, "cx": 8.0, "cy": 6.0},
    5: {"w": 160, "h": 121, "fl_x": 140.0, "fl_y": 130.0, "cx": 80.0, "cy": 60.0},  # x, y differ
}
# Expected (f_x, f_y, c_x, c_y) of each frame at 8x6.
EXPECTED = {i: (7.0, 6.5, 4.25, 2.75) for i in range(6)}
EXPECTED[2] = (9.0, 6.5, 3.5, 2.75)
EXPECTED[4] = (7.5, 6.5, 4.0, 3.0)
EXPECTED[5] = (140.0 * 8 / 160, 130.0 * 6 / 121, 80.0 * 8 / 160, 60.0 * 6 / 121)


def _rotation(rng: np.random.Generator) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


def _pose(i: int) -> np.ndarray:
    pose = np.eye(4)
    pose[:3, :3] = _rotation(np.random.default_rng(i))
    pose[:3, 3] = (i, -0.5 * i, 2.0 + i)
    return pose


def _image(i: int) -> np.ndarray:
    """8x6 RGB uint8, random per frame; frame 1 is RGBA with a half-transparent pixel."""
    img = np.random.default_rng(100 + i).integers(0, 256, (H, W, 3), dtype=np.uint8)
    if i == 1:
        img = np.concatenate([img, np.full((H, W, 1), 255, np.uint8)], axis=-1)
        img[0, 0, 3] = 128
    return img


def _write_image(path: Path, img: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    code = cv2.COLOR_RGBA2BGRA if img.shape[-1] == 4 else cv2.COLOR_RGB2BGR
    assert cv2.imwrite(str(path), cv2.cvtColor(img, code))


def _file_path(i: int) -> str:
    return "images/frame_3" if i == 3 else f"images/frame_{i}.png"  # frame 3: no extension


def _make_scene(root: Path, top: dict | None = None, rgba: bool = True, **meta) -> Path:
    frames = []
    for i in range(6):
        img = _image(i) if rgba or i != 1 else _image(i)[..., :3]
        _write_image(root / "images" / f"frame_{i}.png", img)
        frame = {"file_path": _file_path(i), "transform_matrix": _pose(i).tolist()}
        frames.append(frame | (OVERRIDES.get(i, {}) if top is None else {}))
    content = (GLOBAL if top is None else top) | meta | {"frames": frames}
    (root / "transforms.json").write_text(json.dumps(content))
    return root


def _edit(root: Path, edit) -> None:
    path = root / "transforms.json"
    meta = json.loads(path.read_text())
    edit(meta)
    path.write_text(json.dumps(meta))


def _raw(root: Path, i: int) -> np.ndarray:
    """The file's RGB in [0, 1], read independently of the reader."""
    bgr = cv2.imread(str(root / "images" / f"frame_{i}.png"), cv2.IMREAD_COLOR)
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB).astype(np.float32) / 255.0


def test_intrinsics_global_per_frame_and_rescaled_names_poses_images(tmp_path):
    root = _make_scene(tmp_path)
    train, test = load_nerfstudio(root, hold_every=3)
    assert train.names == ["frame_1", "frame_2", "frame_4", "frame_5"]
    assert test.names == ["frame_0", "frame_3"]
    assert train.images.shape == (4, H, W, 3) and (train.height, train.width) == (H, W)
    np.testing.assert_allclose(train.intrinsics, [EXPECTED[i] for i in (1, 2, 4, 5)], rtol=1e-6)
    np.testing.assert_allclose(test.intrinsics, [EXPECTED[0], EXPECTED[3]], rtol=1e-6)
    assert test.focal == pytest.approx(7.0)
    np.testing.assert_allclose(train.poses, [_pose(i) for i in (1, 2, 4, 5)], atol=1e-6)
    np.testing.assert_allclose(test.images[1], _raw(root, 3), atol=1e-6)
    # frame 1 pixel (0, 0): alpha 128/255 over black.
    a = 128 / 255
    np.testing.assert_allclose(train.images[0, 0, 0], _raw(root, 1)[0, 0] * a, atol=1e-6)
    np.testing.assert_allclose(train.images[0, 1:], _raw(root, 1)[1:], atol=1e-6)
    sizes = [(root / "images" / f"frame_{i}.png").stat().st_size for i in (1, 2, 4, 5)]
    np.testing.assert_array_equal(train.file_bytes, sizes)
    assert (train.near, train.far) == (0.1, 10.0) and not train.ndc


def test_camera_angle_fallbacks(tmp_path):
    # tan(angle_x / 2) = 1/2: f_x = 0.5 * 8 / 0.5 = 8; no fl_y, cx, cy, w, h: f_y = f_x, centre.
    angle = 2.0 * math.atan(0.5)
    train, _ = load_nerfstudio(_make_scene(tmp_path / "a", top={"camera_angle_x": angle}))
    np.testing.assert_allclose(train.intrinsics, np.tile([8.0, 8.0, 4.0, 3.0], (5, 1)), rtol=1e-6)
    # tan(angle_y / 2) = 3/4: f_y = 0.5 * 6 / 0.75 = 4.
    top = {"camera_angle_x": angle, "camera_angle_y": 2.0 * math.atan(0.75)}
    train, _ = load_nerfstudio(_make_scene(tmp_path / "b", top=top))
    np.testing.assert_allclose(train.intrinsics[0], [8.0, 4.0, 4.0, 3.0], rtol=1e-6)
    # a frame's fl_x overrides a top-level camera_angle_x (and vice versa below)
    root = _make_scene(tmp_path / "c", top={"camera_angle_x": angle})
    _edit(root, lambda m: m["frames"][1].update(fl_x=5.0))
    _edit(root, lambda m: m.update(fl_x=6.0) or m["frames"][2].update(camera_angle_x=angle))
    train, _ = load_nerfstudio(root)
    np.testing.assert_allclose(train.intrinsics[:3, 0], [5.0, 8.0, 6.0], rtol=1e-6)


def test_downscale_averages_blocks_and_scales_intrinsics(tmp_path):
    root = _make_scene(tmp_path, rgba=False)
    train, test = load_nerfstudio(root, downscale=2, hold_every=3)
    assert train.images.shape == (4, 3, 4, 3) and (test.height, test.width) == (3, 4)
    want = [np.array(EXPECTED[i]) / 2 for i in (1, 2, 4, 5)]
    np.testing.assert_allclose(train.intrinsics, want, rtol=1e-6)
    block_mean = _raw(root, 2).reshape(3, 2, 4, 2, 3).mean(axis=(1, 3))
    np.testing.assert_allclose(train.images[1], block_mean, atol=1e-6)


def test_split_lists_are_honoured_in_file_order_and_unlisted_frames_not_read(tmp_path):
    lists = {
        "train_filenames": ["images/frame_5.png", "./images/frame_3.png", "images/frame_1.png"],
        "val_filenames": ["images/frame_2.png", "images/frame_0.png"],
    }
    root = _make_scene(tmp_path, **lists)
    (root / "images" / "frame_4.png").unlink()  # in neither list
    train, test = load_nerfstudio(root)
    assert train.names == ["frame_1", "frame_3", "frame_5"]
    assert test.names == ["frame_0", "frame_2"]
    np.testing.assert_allclose(test.poses[1], _pose(2), atol=1e-6)
    # test_filenames, when present, is the test split rather than val_filenames
    _edit(root, lambda m: m.update(test_filenames=["images/frame_3"]))
    assert load_nerfstudio(root)[1].names == ["frame_3"]


def test_hold_every_rule_without_lists(tmp_path):
    root = _make_scene(tmp_path, train_filenames=["images/frame_1.png"])  # alone: ignored
    train, test = load_nerfstudio(root, hold_every=2)
    assert test.names == ["frame_0", "frame_2", "frame_4"]
    assert train.names == ["frame_1", "frame_3", "frame_5"]
    train, test = load_nerfstudio(root)  # default 8: frame 0 only
    assert test.names == ["frame_0"] and len(train) == 5


def test_repeated_stems_are_named_by_relative_path(tmp_path):
    for sub in ("a", "b"):
        _write_image(tmp_path / sub / "x.png", _image(0))
    frames = [{"file_path": f"./{s}/x.png", "transform_matrix": np.eye(4).tolist()} for s in "ab"]
    (tmp_path / "transforms.json").write_text(json.dumps(GLOBAL | {"frames": frames}))
    train, test = load_nerfstudio(tmp_path, hold_every=2)
    assert test.names == ["a/x"] and train.names == ["b/x"]


@pytest.mark.parametrize("downscale", [1, 2])
def test_ray_through_pixel_passes_through_point_projected_with_file_intrinsics(tmp_path, downscale):
    root = _make_scene(tmp_path)
    train, _ = load_nerfstudio(root, downscale=downscale, hold_every=100)
    for n, i in enumerate(range(1, 6)):
        meta = GLOBAL | OVERRIDES.get(i, {})
        w, h = meta["w"], meta["h"]
        fx, fy = meta["fl_x"], meta["fl_y"]
        cx, cy = meta["cx"], meta["cy"]
        k = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])  # OpenCV/COLMAP, corner origin
        u, v = 3 // downscale + 2, 1
        # the centre of pixel (u, v) of the loaded image, in the file's w x h pixel units
        x = (u + 0.5) * w / train.width
        y = (v + 0.5) * h / train.height
        depth = 2.5
        p_cv = depth * np.linalg.solve(k, [x, y, 1.0])  # camera frame x right, y down, z ahead
        c2w_cv = _pose(i) @ np.diag([1.0, -1.0, -1.0, 1.0])
        point = c2w_cv[:3, :3] @ p_cv + c2w_cv[:3, 3]
        rays = view_rays(train, n)
        o, d = rays.origins[v, u].double().numpy(), rays.dirs[v, u].double().numpy()
        np.testing.assert_allclose(o + depth * d, point, atol=1e-4)


def _cv_matrix(i: int) -> np.ndarray:
    fx, fy, cx, cy = EXPECTED[i]  # OpenCV centres pixels on integers: half a pixel less
    return np.array([[fx, 0, cx - 0.5], [0, fy, cy - 0.5], [0, 0, 1.0]])


def test_opencv_distortion_is_undistorted_like_cv2(tmp_path):
    coeffs = {"k1": 0.3, "k2": -0.05, "p1": 0.01, "p2": -0.02, "k3": 0.01}
    root = _make_scene(tmp_path, rgba=False, camera_model="OPENCV", **coeffs)
    train, _ = load_nerfstudio(root, hold_every=100)
    dist = np.array([0.3, -0.05, 0.01, -0.02, 0.01])
    for n, i in enumerate(range(1, 6)):
        raw = _raw(root, i)
        want = cv2.undistort(raw, _cv_matrix(i), dist)
        np.testing.assert_allclose(train.images[n], want, atol=1e-6)
        assert np.abs(train.images[n] - raw).max() > 0.05


def test_fisheye_distortion_is_undistorted_like_cv2_fisheye(tmp_path):
    coeffs = {"k1": 0.1, "k2": 0.02, "k3": 0.0, "k4": 0.01}
    root = _make_scene(tmp_path, rgba=False, camera_model="OPENCV_FISHEYE", **coeffs)
    train, _ = load_nerfstudio(root, hold_every=100)
    k = _cv_matrix(2)
    want = cv2.fisheye.undistortImage(_raw(root, 2), k, np.array([0.1, 0.02, 0.0, 0.01]), Knew=k)
    np.testing.assert_allclose(train.images[1], want, atol=1e-6)
    assert np.abs(train.images[1] - _raw(root, 2)).max() > 0.05


@pytest.mark.parametrize(
    "meta",
    [{"camera_model": "OPENCV", "k1": 0.0, "p2": 0.0}, {"camera_model": "PINHOLE", "k1": 0.3}],
)
def test_zero_coefficients_or_pinhole_leave_images_unchanged(tmp_path, meta):
    train, _ = load_nerfstudio(_make_scene(tmp_path, rgba=False, **meta), hold_every=100)
    for n, i in enumerate(range(1, 6)):
        np.testing.assert_array_equal(train.images[n], _raw(tmp_path, i))


def test_registry_entry_reads_through_load_dataset(tmp_path):
    root = _make_scene(tmp_path / "scene")
    cfg = NerfstudioConfig(
        name="nerfstudio", root=str(root), hold_every=3, test_views=None, near=0.5, far=5.0
    )
    train, test = load_dataset(cfg, tmp_path / "cache")
    assert len(train) == 4 and test.names == ["frame_0", "frame_3"]
    assert (train.near, train.far) == (0.5, 5.0)
    np.testing.assert_allclose(train.intrinsics[1], EXPECTED[2], rtol=1e-6)


def _frame(i: int, **values):
    return lambda m: m["frames"][i].update(values)


def _set(**values):
    return lambda m: m.update(values)


BAD_CASES = {
    "missing_file": (lambda r: (r / "transforms.json").unlink(), "transforms.json.*not exist"),
    "bad_json": (lambda r: (r / "transforms.json").write_text("{oops"), "transforms.json.*JSON"),
    "no_frames": (lambda r: _edit(r, lambda m: m.pop("frames")), "transforms.json.*'frames'"),
    "no_file_path": (
        lambda r: _edit(r, lambda m: m["frames"][2].pop("file_path")),
        "transforms.json: frame 2.*'file_path'",
    ),
    "no_matrix": (
        lambda r: _edit(r, lambda m: m["frames"][3].pop("transform_matrix")),
        "transforms.json: frame 3.*'transform_matrix'",
    ),
    "matrix_3x4": (
        lambda r: _edit(r, _frame(1, transform_matrix=np.eye(4)[:3].tolist())),
        "transforms.json: frame 1 'transform_matrix' is not a 4x4",
    ),
    "matrix_nan": (
        lambda r: _edit(r, _frame(5, transform_matrix=np.full((4, 4), np.nan).tolist())),
        "transforms.json: frame 5 'transform_matrix' has non-finite",
    ),
    "zero_focal": (lambda r: _edit(r, _set(fl_x=0.0)), "transforms.json: frame 0 'fl_x'.*positive"),
    "negative_focal": (
        lambda r: _edit(r, _frame(2, fl_y=-1.0)),
        "transforms.json: frame 2 'fl_y'.*positive",
    ),
    "string_focal": (lambda r: _edit(r, _set(cx="4")), "transforms.json: frame 0 'cx'.*number"),
    "no_focal": (lambda r: _edit(r, lambda m: m.pop("fl_x")), "transforms.json: frame 0.*'fl_x'"),
    "model": (
        lambda r: _edit(r, _set(camera_model="EQUIRECTANGULAR")),
        "transforms.json: frame 0 camera_model 'EQUIRECTANGULAR'",
    ),
    "missing_image": (lambda r: (r / "images" / "frame_2.png").unlink(), "frame_2.png.*not exist"),
    "missing_bare": (lambda r: (r / "images" / "frame_3.png").unlink(), "frame_3.*also tried"),
    "garbage_image": (
        lambda r: (r / "images" / "frame_1.png").write_bytes(b"no"),
        "frame_1.png.*decoded",
    ),
    "size_mismatch": (
        lambda r: _write_image(r / "images" / "frame_5.png", np.zeros((12, 16, 3), np.uint8)),
        "frame_5.png: image size",
    ),
    "unknown_listed": (
        lambda r: _edit(r, _set(train_filenames=["images/frame_1.png", "x.png"], val_filenames=[])),
        "transforms.json: 'train_filenames' names 'x.png'",
    ),
    "empty_test_list": (
        lambda r: _edit(r, _set(train_filenames=["images/frame_1.png"], val_filenames=[])),
        "transforms.json: the test split is empty",
    ),
    "empty_train_list": (
        lambda r: _edit(r, _set(train_filenames=[], test_filenames=["images/frame_1.png"])),
        "transforms.json: the train split is empty",
    ),
    "one_frame": (
        lambda r: _edit(r, lambda m: m.update(frames=m["frames"][:1])),
        "transforms.json: the train split is empty",
    ),
    "repeated_path": (
        lambda r: _edit(r, _frame(4, file_path="./images/frame_0.png")),
        "transforms.json: several frames.*frame_0.png",
    ),
    "same_image_with_suffix": (  # frame 3's file_path has no suffix: it finds this file
        lambda r: _edit(r, _frame(0, file_path="images/frame_3.png")),
        "transforms.json: frames 0 and 3 name the same image 'images/frame_3.png'",
    ),
}


@pytest.mark.parametrize("case", sorted(BAD_CASES))
def test_bad_inputs_raise_dataset_error_naming_file_and_field(tmp_path, case):
    root = _make_scene(tmp_path)
    damage, pattern = BAD_CASES[case]
    damage(root)
    with pytest.raises(DatasetError, match=pattern) as info:
        load_nerfstudio(root)
    assert str(info.value).startswith(str(root)) and "\n" not in str(info.value)
