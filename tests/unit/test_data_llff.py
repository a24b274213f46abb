"""LLFF reader and NDC rays: a tiny generated scene on disk, and the real fern when present."""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from ddnerf.data import DatasetError, LLFFConfig, load_dataset
from ddnerf.data.rays import camera_rays, ndc_rays, view_rays
from ddnerf.data.readers.llff import load_llff

FULL_H, FULL_W, FULL_F = 48, 64, 60.0
FERN = Path(os.environ.get("DDNERF_DATA", Path(__file__).parents[3] / "shared" / "data"))
FERN = FERN / "nerf_llff_data" / "fern"


def _llff_row(c2w_views: np.ndarray, near: float, far: float) -> np.ndarray:
    """One poses_bounds row from a camera-to-world in views axes (right, up, back)."""
    right, up, back, t = (c2w_views[:3, i] for i in range(4))
    pose = np.stack([-up, right, back, t], axis=1)  # LLFF columns: down, right, back
    hwf = np.array([[FULL_H], [FULL_W], [FULL_F]])
    return np.concatenate([np.concatenate([pose, hwf], axis=1).reshape(-1), [near, far]])


def _cameras(n: int) -> np.ndarray:
    """n forward-facing cameras on a small grid at z = 0, all looking down −z."""
    poses = np.tile(np.eye(4), (n, 1, 1))
    for i in range(n):
        poses[i, :3, 3] = (0.3 * (i % 4) - 0.45, 0.2 * (i // 4) - 0.2, 0.0)
    return poses


def make_llff(root: Path, n: int = 10, factor: int = 2, bounds=(2.0, 20.0)) -> Path:
    """A tiny LLFF scene: poses_bounds.npy and images_<factor>/ with one colour per image."""
    root.mkdir(parents=True, exist_ok=True)
    rows = [_llff_row(c, *bounds) for c in _cameras(n)]
    np.save(root / "poses_bounds.npy", np.stack(rows))
    folder = root / f"images_{factor}"
    folder.mkdir()
    for i in range(n):
        img = np.full((FULL_H // factor, FULL_W // factor, 3), (10 * i, 100, 200), np.uint8)
        assert cv2.imwrite(str(folder / f"img{i:03d}.png"), img)
    return root


def test_poses_are_reordered_scaled_and_recentred(tmp_path) -> None:
    train, test = load_llff(make_llff(tmp_path / "s"), downscale=2)
    # hold-out rule: images 0 and 8 of 10 are the test split
    assert test.names == ["img000", "img008"]
    assert train.names == [f"img{i:03d}" for i in range(10) if i % 8]
    assert (train.height, train.width) == (24, 32)
    assert train.focal == pytest.approx(FULL_F / 2)
    poses = np.concatenate([train.poses, test.poses])
    assert poses.shape == (10, 4, 4)
    np.testing.assert_allclose(poses[:, :3, :3], np.tile(np.eye(3), (10, 1, 1)), atol=1e-6)
    centers = poses[:, :3, 3]
    np.testing.assert_allclose(centers.mean(0), 0.0, atol=1e-6)
    # scale: nearest bound 2 -> 1 / 0.75, so translations grow by 1 / (0.75 * 2)
    scale = 1.0 / (0.75 * 2.0)
    np.testing.assert_allclose(np.ptp(centers[:, 0]), 0.9 * scale, rtol=1e-5)
    assert train.ndc and (train.near, train.far) == (0.0, 1.0)


def test_without_ndc_the_bounds_set_near_and_far(tmp_path) -> None:
    train, _ = load_llff(make_llff(tmp_path / "s"), downscale=2, ndc=False)
    scale = 1.0 / (0.75 * 2.0)
    assert not train.ndc
    assert train.near == pytest.approx(0.9 * 2.0 * scale)
    assert train.far == pytest.approx(20.0 * scale)


def test_ndc_rays_start_on_the_near_plane_and_reach_infinity(tmp_path) -> None:
    train, _ = load_llff(make_llff(tmp_path / "s"), downscale=2)
    rays = view_rays(train, 3)
    torch.testing.assert_close(rays.origins[..., 2], torch.full((24, 32), -1.0))
    torch.testing.assert_close((rays.origins + rays.dirs)[..., 2], torch.full((24, 32), 1.0))
    # the colour branch sees the world direction, not the NDC one
    _, world = camera_rays(24, 32, train.focal, torch.from_numpy(train.poses[3]))
    torch.testing.assert_close(rays.viewdirs, world)


def test_ndc_maps_world_points_on_a_ray_onto_the_ndc_ray() -> None:
    o = torch.tensor([[0.1, -0.2, 0.0]], dtype=torch.float64)
    d = torch.tensor([[0.3, 0.1, -1.0]], dtype=torch.float64)
    o_n, d_n = ndc_rays(o, d, 24, 32, 30.0, 30.0, near=1.0)
    ax, ay = -2 * 30.0 / 32, -2 * 30.0 / 24
    for t in (1.5, 4.0, 40.0):  # a world point at depth t, projected by hand
        x, y, z = (o + t * d)[0].tolist()
        ndc = torch.tensor([ax * x / z, ay * y / z, 1 + 2 / z], dtype=torch.float64)
        # it lies on the NDC ray, at the parameter its z' gives
        s = (ndc[2] - o_n[0, 2]) / d_n[0, 2]
        torch.testing.assert_close(o_n[0] + s * d_n[0], ndc)
        assert 0.0 < float(s) < 1.0


def test_other_factors_are_shrunk_from_a_folder_that_divides_them(tmp_path) -> None:
    train, _ = load_llff(make_llff(tmp_path / "s", factor=2), downscale=4)
    assert (train.height, train.width) == (12, 16)
    assert train.focal == pytest.approx(FULL_F / 4)
    with pytest.raises(DatasetError, match=r"no image folder for downscale 3.*images_2"):
        load_llff(tmp_path / "s", downscale=3)


def test_dataset_config_reads_llff_with_sparse_views(tmp_path) -> None:
    root = make_llff(tmp_path / "s")
    cfg = LLFFConfig(name="llff", root=str(root), downscale=2, num_views=3, test_views=None)
    train, test = load_dataset(cfg, tmp_path / "cache")
    assert len(train) == 3 and test.names == ["img000", "img008"]
    assert set(train.names).isdisjoint(test.names)


@pytest.mark.parametrize(
    ("damage", "expected"),
    [
        ("shape", r"poses_bounds\.npy: has shape \[10, 16\], expected \[N, 17\]"),
        ("nan", r"poses_bounds\.npy: row 4 has non-finite values"),
        ("bounds", r"poses_bounds\.npy: row 0 has depth bounds"),
        ("count", r"images_2: holds 9 images but .*poses_bounds\.npy has 10 poses"),
        ("missing", r"poses_bounds\.npy: poses file does not exist"),
        ("corrupt", r"img003\.png: image could not be decoded"),
    ],
)
def test_bad_llff_scenes_name_the_file_and_the_numbers(tmp_path, damage, expected) -> None:
    root = make_llff(tmp_path / "s")
    arr = np.load(root / "poses_bounds.npy")
    if damage == "shape":
        np.save(root / "poses_bounds.npy", arr[:, :16])
    elif damage == "nan":
        arr[4, 3] = np.nan
        np.save(root / "poses_bounds.npy", arr)
    elif damage == "bounds":
        arr[0, 15] = -1.0
        np.save(root / "poses_bounds.npy", arr)
    elif damage == "count":
        (root / "images_2" / "img009.png").unlink()
    elif damage == "missing":
        (root / "poses_bounds.npy").unlink()
    elif damage == "corrupt":
        (root / "images_2" / "img003.png").write_bytes(b"\x89PNG\r\n\x1a\n broken")
    with pytest.raises(DatasetError, match=expected):
        load_llff(root, downscale=2)


@pytest.mark.skipif(not FERN.is_dir(), reason="real fern scene not available")
def test_real_fern_loads_from_images_8() -> None:
    train, test = load_llff(FERN, downscale=8)
    assert (len(train), len(test)) == (17, 3)
    assert test.names == ["image000", "image008", "image016"]
    assert (train.height, train.width) == (378, 504)
    assert train.focal == pytest.approx(3260.526333 / 8, rel=1e-6)
    centers = np.concatenate([train.poses, test.poses])[:, :3, 3]
    np.testing.assert_allclose(centers.mean(0), 0, atol=1e-5)
    # the cameras look down −z after recentring, so every NDC ray starts on the near plane
    rays = view_rays(train, 0)
    torch.testing.assert_close(rays.origins[..., 2], torch.full((378, 504), -1.0))
    assert 0.0 < float(train.images.mean()) < 1.0
