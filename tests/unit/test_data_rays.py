"""Camera rays, the ray batcher, and the dataset config schema."""

import math
from pathlib import Path

import numpy as np
import pytest
import torch
from omegaconf import OmegaConf

from ddnerf.config import to_config
from ddnerf.data import (
    BlenderConfig,
    ProceduralConfig,
    RayBatcher,
    Views,
    camera_rays,
    evenly_spaced,
)


def test_identity_pose_centre_and_corner_rays():
    o, d = camera_rays(5, 5, 4.0, torch.eye(4))
    assert o.shape == d.shape == (5, 5, 3)
    torch.testing.assert_close(d[2, 2], torch.tensor([0.0, 0.0, -1.0]))
    # pixel (row 0, col 0) centre: u = (0.5 - 2.5) / 4 = -0.5, v = -(0.5 - 2.5) / 4 = +0.5
    torch.testing.assert_close(d[0, 0], torch.tensor([-0.5, 0.5, -1.0]))
    torch.testing.assert_close(o, torch.zeros(5, 5, 3))


def test_non_square_image_and_rotated_translated_pose():
    # rotation of 90 degrees about world z: camera x -> world y, camera y -> world -x
    c2w = torch.tensor(
        [[0.0, -1.0, 0.0, 1.0], [1.0, 0.0, 0.0, 2.0], [0.0, 0.0, 1.0, 3.0], [0, 0, 0, 1.0]],
        dtype=torch.float64,
    )
    o, d = camera_rays(3, 5, 2.0, c2w)
    assert d.shape == (3, 5, 3) and d.dtype == torch.float64
    # camera-frame d at (row 0, col 0): ((0.5 - 2.5) / 2, -(0.5 - 1.5) / 2, -1) = (-1, 0.5, -1)
    # world: R @ (-1, 0.5, -1) = (-0.5, -1, -1)
    torch.testing.assert_close(d[0, 0], torch.tensor([-0.5, -1.0, -1.0], dtype=torch.float64))
    torch.testing.assert_close(o[2, 4], torch.tensor([1.0, 2.0, 3.0], dtype=torch.float64))


def _views() -> Views:
    images = np.arange(2 * 2 * 3 * 3, dtype=np.float32).reshape(2, 2, 3, 3) / 36.0
    poses = np.stack([np.eye(4), np.eye(4)]).astype(np.float32)
    poses[1, :3, 3] = (0.0, 0.0, 5.0)
    return Views(images, poses, 1.5, 2, 3, 2.0, 6.0, ["a", "b"])


def test_ray_batcher_triples_are_consistent_and_seeded():
    views = _views()
    batcher = RayBatcher(views, 64, torch.Generator().manual_seed(0))
    assert batcher.num_rays == 12
    o, d, rgb, viewdirs, frame = batcher.next()
    assert viewdirs is d  # world rays: the field sees the sampling direction
    assert o.shape == d.shape == rgb.shape == (64, 3) and rgb.dtype == torch.float32
    # every colour is unique: its index m = 3 * pixel tells the view and pixel
    m = torch.round(rgb[:, 0] * 36).long() // 3
    view, pix = m // 6, m % 6
    assert torch.equal(frame, view)  # each ray knows its view (pose refinement moves it)
    torch.testing.assert_close(o[:, 2], torch.where(view == 1, 5.0, 0.0))
    for k in range(64):
        _, dirs = camera_rays(2, 3, 1.5, torch.from_numpy(views.poses[view[k].item()]))
        torch.testing.assert_close(d[k], dirs.reshape(-1, 3)[pix[k]])
    again = RayBatcher(views, 64, torch.Generator().manual_seed(0)).next()
    torch.testing.assert_close(again[2], rgb)
    seen = torch.cat([batcher.next()[2] for _ in range(20)])
    assert len(torch.unique(seen[:, 0])) == 12  # all pixels are drawn


def test_rays_module_stays_out_of_torch_distributed():
    import ddnerf.data.rays as rays

    assert "torch.distributed" not in Path(rays.__file__).read_text()


def test_evenly_spaced_matches_lego_test_views():
    np.testing.assert_array_equal(evenly_spaced(200, 8), np.arange(0, 200, 25))
    np.testing.assert_array_equal(evenly_spaced(10, 4), [0, 3, 5, 8])  # 0, 2.5, 5, 7.5 half up
    with pytest.raises(ValueError, match="test_views=9"):
        evenly_spaced(8, 9)


@pytest.mark.parametrize(
    ("overrides", "field"),
    [
        ({"name": "lego"}, "procedural"),
        ({"name": "blender"}, "root"),
        ({"partition": "random"}, "interleave"),
        ({"downscale": 0}, "downscale"),
        ({"num_views": 0}, "num_views"),
        ({"test_views": 0}, "test_views"),
        ({"near": 6.0, "far": 2.0}, "near"),
        ({"near": 0.0}, "near"),
        ({"resolution": 4}, "resolution"),
        ({"train_views": 0}, "train_views"),
    ],
)
def test_config_rejects_bad_values_naming_the_field(overrides, field):
    with pytest.raises(ValueError, match=field):
        to_config({"dataset": overrides})


def test_config_works_as_a_hydra_structured_config():
    base = OmegaConf.structured(BlenderConfig)
    merged = OmegaConf.merge(base, {"name": "blender", "root": "scenes/lego", "num_views": 4})
    cfg = OmegaConf.to_object(merged)
    assert isinstance(cfg, BlenderConfig) and cfg.num_views == 4 and cfg.root == "scenes/lego"
    with pytest.raises(ValueError, match="partition"):
        OmegaConf.to_object(OmegaConf.merge(base, {"root": "x", "partition": "nope"}))
    assert ProceduralConfig().near == 2.0 and math.isclose(ProceduralConfig().far, 6.0)
