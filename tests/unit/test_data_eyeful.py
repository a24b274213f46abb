"""Eyeful Tower reader on a tiny scene written into tmp_path in the Eyeful layout."""

import json
import logging
from pathlib import Path

import cv2
import numpy as np
import pytest

from ddnerf.data import DatasetError, EyefulConfig, load_dataset
from ddnerf.data.rays import view_rays
from ddnerf.data.readers.eyeful import load_eyeful

FULL = (5784, 8660)  # (width, height) that K refers to
FOLDERS = {"images-jpeg-1k": (8, 12), "images-jpeg-2k": (16, 24)}  # (W, H), portrait
IDS = ["10/10_DSC0001", "10/10_DSC0002", "11/11_DSC0001", "12/12_DSC0001", "17/17_DSC0001"]
TRAIN, TEST = IDS[:3], IDS[4:]  # 12/12_DSC0001 is in neither split and has no image files
RADIAL = ("RadialAndTangential", [0.0] * 5)

# Camera 0 by hand: Eyeful (y-up) centre (1, 1.5, 2), looking along Eyeful -z, level, so the
# OpenCV axes are x = +x, y = -y, z = -z. T = (world-to-camera) = [R^T | -R^T t].
T0 = np.array([[1, 0, 0, -1], [0, -1, 0, 1.5], [0, 0, -1, 2], [0, 0, 0, 1.0]])
# In ddnerf (z-up: x, y, z = Eyeful z, x, y) it sits at (2, 1, 1.5); its right is Eyeful +x =
# our +y, up is Eyeful +y = our +z, backwards is Eyeful +z = our +x.
C2W0 = np.array([[0, 0, 1, 2], [1, 0, 0, 1], [0, 1, 0, 1.5], [0, 0, 0, 1.0]])


def _intrinsics(n: int) -> np.ndarray:
    fx, cx, cy = 4000.0 + 50 * n, 2900.0 - 40 * n, 4320.0 + 30 * n
    return np.array([[fx, 0, cx], [0, 4010.0, cy], [0, 0, 1]])


def _pose(n: int) -> np.ndarray:
    """Known OpenGL camera-to-world in the z-up world."""
    if n == 0:
        return C2W0
    q, r = np.linalg.qr(np.random.default_rng(n).normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    pose = np.eye(4)
    pose[:3, :3] = q if np.linalg.det(q) > 0 else -q
    pose[:3, 3] = (0.5 * n, 1.0 - n, 1.2 + 0.1 * n)
    return pose


def _world_to_camera(c2w: np.ndarray) -> np.ndarray:
    """Undo the reader's conversion: z-up OpenGL c2w -> Eyeful (y-up, OpenCV) world-to-camera."""
    eyeful = np.eye(4)
    eyeful[:3] = c2w[[1, 2, 0]]  # our (x, y, z) = Eyeful (z, x, y)
    eyeful[:3, 1:3] *= -1.0
    return np.linalg.inv(eyeful)


def _image(n: int, size: tuple[int, int]) -> np.ndarray:
    return np.random.default_rng(10 + n).integers(0, 256, (size[1], size[0], 3), dtype=np.uint8)


def _write_jpeg(path: Path, rgb: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))


def _make_scene(root: Path, lens: tuple = RADIAL, folders: dict = FOLDERS) -> Path:
    krt = []
    for n, cid in enumerate(IDS):
        w2c = T0 if n == 0 else _world_to_camera(_pose(n))
        model, coeffs = lens
        krt.append(
            {
                "cameraId": cid,
                "K": _intrinsics(n).T.tolist(),  # column-major
                "T": w2c.T.tolist(),  # column-major
                "width": FULL[0],
                "height": FULL[1],
                "distortionModel": model,
                "distortion": coeffs,
                "frameId": n,
            }
        )
        for folder, size in folders.items():
            if cid in TRAIN + TEST:
                _write_jpeg(root / folder / f"{cid}.jpg", _image(n, size))
    (root / "cameras.json").write_text(json.dumps({"KRT": krt}))
    (root / "splits.json").write_text(json.dumps({"train": TRAIN[::-1], "test": TEST}))
    return root


def _raw(root: Path, folder: str, cid: str) -> np.ndarray:
    bgr = cv2.imread(str(root / folder / f"{cid}.jpg"), cv2.IMREAD_COLOR)
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB).astype(np.float32) / 255.0


def _scaled(n: int, size: tuple[int, int]) -> np.ndarray:
    """(f_x, f_y, c_x, c_y) of camera n for a (W, H) image: per-axis factors W/width, H/height."""
    k = _intrinsics(n)
    sx, sy = size[0] / FULL[0], size[1] / FULL[1]
    return np.array([k[0, 0] * sx, k[1, 1] * sy, k[0, 2] * sx, k[1, 2] * sy])


def test_hand_made_camera_pose_is_z_up_opengl(tmp_path):
    train, _ = load_eyeful(_make_scene(tmp_path))
    np.testing.assert_allclose(train.poses[0], C2W0, atol=1e-6)


def test_poses_splits_names_and_smallest_folder(tmp_path):
    root = _make_scene(tmp_path)
    train, test = load_eyeful(root)
    assert train.names == ["10_DSC0001", "10_DSC0002", "11_DSC0001"]  # cameras.json order
    assert test.names == ["17_DSC0001"]
    np.testing.assert_allclose(train.poses, [_pose(n) for n in range(3)], atol=1e-5)
    np.testing.assert_allclose(test.poses[0], _pose(4), atol=1e-5)
    assert train.images.shape == (3, 12, 8, 3)  # images-jpeg-1k, the smallest
    np.testing.assert_allclose(train.intrinsics, [_scaled(n, (8, 12)) for n in range(3)], rtol=1e-6)
    np.testing.assert_allclose(test.images[0], _raw(root, "images-jpeg-1k", IDS[4]), atol=1e-6)
    sizes = [(root / "images-jpeg-1k" / f"{c}.jpg").stat().st_size for c in TRAIN]
    np.testing.assert_array_equal(train.file_bytes, sizes)
    assert (train.near, train.far) == (0.1, 8.0)


def test_images_override_and_downscale_scale_intrinsics(tmp_path):
    root = _make_scene(tmp_path)
    train, _ = load_eyeful(root, images="images-jpeg-2k")
    assert train.images.shape == (3, 24, 16, 3)
    np.testing.assert_allclose(train.intrinsics[2], _scaled(2, (16, 24)), rtol=1e-6)
    half, _ = load_eyeful(root, images="images-jpeg-2k", downscale=2)
    assert half.images.shape == (3, 12, 8, 3)
    np.testing.assert_allclose(half.intrinsics, [_scaled(n, (8, 12)) for n in range(3)], rtol=1e-6)
    block_mean = _raw(root, "images-jpeg-2k", IDS[1]).reshape(12, 2, 8, 2, 3).mean(axis=(1, 3))
    np.testing.assert_allclose(half.images[1], block_mean, atol=1e-6)


@pytest.mark.parametrize("folder", sorted(FOLDERS))
def test_ray_through_pixel_passes_through_point_projected_with_k_and_t(tmp_path, folder):
    root = _make_scene(tmp_path)
    train, test = load_eyeful(root, images=folder)
    views, cams = (train, [0, 1, 2]) if folder.endswith("1k") else (test, [4])
    size = FOLDERS[folder]
    for k, n in enumerate(cams):
        u, v, depth = 6, 2, 1.7
        # the centre of pixel (u, v) in full-resolution pixels, where K applies
        x, y = (u + 0.5) * FULL[0] / size[0], (v + 0.5) * FULL[1] / size[1]
        p_cam = depth * np.linalg.solve(_intrinsics(n), [x, y, 1.0])  # OpenCV camera frame
        w2c = T0 if n == 0 else _world_to_camera(_pose(n))
        p_eyeful = np.linalg.solve(w2c, [*p_cam, 1.0])[:3]  # y-up world
        point = p_eyeful[[2, 0, 1]]  # z-up world: (x, y, z) = Eyeful (z, x, y)
        rays = view_rays(views, k)
        o, d = rays.origins[v, u].double().numpy(), rays.dirs[v, u].double().numpy()
        np.testing.assert_allclose(o + depth * d, point, atol=1e-4)


def _cv_matrix(n: int, size: tuple[int, int]) -> np.ndarray:
    fx, fy, cx, cy = _scaled(n, size)  # OpenCV centres pixels on integers: half a pixel less
    return np.array([[fx, 0, cx - 0.5], [0, fy, cy - 0.5], [0, 0, 1.0]])


def test_radial_tangential_is_undistorted_like_cv2(tmp_path):
    coeffs = [0.2, -0.03, 0.01, -0.02, 0.005]  # k1, k2, p1, p2, k3
    root = _make_scene(tmp_path, lens=("RadialAndTangential", coeffs))
    train, _ = load_eyeful(root)
    raw = _raw(root, "images-jpeg-1k", IDS[1])
    want = cv2.undistort(raw, _cv_matrix(1, (8, 12)), np.array(coeffs))
    np.testing.assert_allclose(train.images[1], want, atol=1e-6)
    assert np.abs(train.images[1] - raw).max() > 0.05


def test_fisheye_is_undistorted_like_cv2_fisheye_and_warns_about_tangential(tmp_path, caplog):
    coeffs = [0.1, 0.02, -0.01, 0.0, 0.0, 0.0, 0.001, 0.0]  # k1, k2, k3, _, _, _, p1, p2
    root = _make_scene(tmp_path, lens=("Fisheye", coeffs))
    with caplog.at_level(logging.WARNING, logger="ddnerf.data.readers.eyeful"):
        train, _ = load_eyeful(root)
    assert "p1, p2 of 4 fisheye image(s) ignored" in caplog.text
    raw = _raw(root, "images-jpeg-1k", IDS[2])
    k = _cv_matrix(2, (8, 12))
    want = cv2.fisheye.undistortImage(raw, k, np.array([0.1, 0.02, -0.01, 0.0]), Knew=k)
    np.testing.assert_allclose(train.images[2], want, atol=1e-6)
    assert np.abs(train.images[2] - raw).max() > 0.05


def test_registry_entry_reads_through_load_dataset(tmp_path):
    root = _make_scene(tmp_path / "scene")
    cfg = EyefulConfig(
        name="eyeful", root=str(root), images="images-jpeg-2k", test_views=None, near=0.1, far=8.0
    )
    train, test = load_dataset(cfg, tmp_path / "cache")
    assert (train.height, train.width) == (24, 16) and test.names == ["17_DSC0001"]
    np.testing.assert_allclose(train.poses[0], C2W0, atol=1e-6)


def _edit_camera(root: Path, n: int, **values) -> None:
    path = root / "cameras.json"
    meta = json.loads(path.read_text())
    meta["KRT"][n].update(values)
    path.write_text(json.dumps(meta))


def _drop_key(root: Path, n: int, key: str) -> None:
    path = root / "cameras.json"
    meta = json.loads(path.read_text())
    del meta["KRT"][n][key]
    path.write_text(json.dumps(meta))


def _image_path(root: Path, cid: str) -> Path:
    return root / "images-jpeg-1k" / f"{cid}.jpg"


BAD_CASES = {
    "no_cameras": (lambda r: (r / "cameras.json").unlink(), "cameras.json.*not exist"),
    "no_splits": (lambda r: (r / "splits.json").unlink(), "splits.json.*not exist"),
    "bad_json": (lambda r: (r / "cameras.json").write_text("[1,"), "cameras.json.*invalid JSON"),
    "no_krt": (lambda r: (r / "cameras.json").write_text("{}"), "cameras.json.*'KRT'"),
    "missing_key": (
        lambda r: _drop_key(r, 2, "T"),
        "cameras.json: KRT entry 2 is missing key 'T'",
    ),
    "unknown_id": (
        lambda r: (r / "splits.json").write_text(json.dumps({"train": ["1/1_X"], "test": TEST})),
        "splits.json: 'train' names '1/1_X', not in .*cameras.json",
    ),
    "missing_image": (lambda r: _image_path(r, IDS[2]).unlink(), "11_DSC0001.jpg.*not exist"),
    "nan_k": (
        lambda r: _edit_camera(r, 1, K=np.full((3, 3), np.nan).tolist()),
        "cameras.json: camera '10/10_DSC0002' 'K' has non-finite",
    ),
    "nan_t": (
        lambda r: _edit_camera(r, 0, T=np.full((4, 4), np.inf).tolist()),
        "cameras.json: camera '10/10_DSC0001' 'T' has non-finite",
    ),
    "singular_t": (
        lambda r: _edit_camera(r, 2, T=np.zeros((4, 4)).tolist()),
        "cameras.json: camera '11/11_DSC0001' 'T' is singular",
    ),
    "t_3x3": (
        lambda r: _edit_camera(r, 2, T=np.eye(3).tolist()),
        "cameras.json: camera '11/11_DSC0001' 'T' is not a 4x4",
    ),
    "model": (
        lambda r: _edit_camera(r, 4, distortionModel="Equirect"),
        "cameras.json: camera '17/17_DSC0001' has distortionModel 'Equirect'",
    ),
    "coefficients": (
        lambda r: _edit_camera(r, 1, distortion=[0.1, 0.2]),
        "cameras.json: camera '10/10_DSC0002' has 2 distortion coefficients",
    ),
    "size_mismatch": (
        lambda r: _write_jpeg(_image_path(r, IDS[1]), _image(1, (16, 24))),
        "10_DSC0002.jpg: image size",
    ),
    "no_folder": (
        lambda r: [p.rename(r / f"other-{p.name}") for p in r.glob("images-jpeg-*")],
        "no image folder",
    ),
}


@pytest.mark.parametrize("case", sorted(BAD_CASES))
def test_bad_inputs_raise_dataset_error_naming_the_file(tmp_path, case):
    root = _make_scene(tmp_path)
    damage, pattern = BAD_CASES[case]
    damage(root)
    with pytest.raises(DatasetError, match=pattern) as info:
        load_eyeful(root)
    assert str(info.value).startswith(str(root)) and "\n" not in str(info.value)


def test_named_folder_must_exist(tmp_path):
    root = _make_scene(tmp_path)
    with pytest.raises(DatasetError, match="images-jpeg-4k: image folder does not exist"):
        load_eyeful(root, images="images-jpeg-4k")
