"""The SDF field, its rendering and losses, and the frame stream of online mapping."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from ddnerf.config import to_config
from ddnerf.data.stream import FrameStream, RGBDBatcher
from ddnerf.data.views import Views
from ddnerf.models import SDFConfig, build_model
from ddnerf.models.sdf import one_blob
from ddnerf.rendering.sdf import (
    depth_guided_samples,
    first_crossing,
    rgbd_losses,
    sdf_weights,
    surface_render,
)

TAU = 0.1


class Plane(torch.nn.Module):
    """The analytic field of the plane z = −D seen from the origin down −z: ŝ = (z + D)/τ."""

    def __init__(self, depth: float) -> None:
        super().__init__()
        self.depth = depth

    def forward(self, points):
        s = (points[..., 2] + self.depth) / TAU
        return s, torch.ones(*points.shape[:-1], 3) * 0.25

    def distance(self, points):
        return self(points)[0]


def rays(n: int) -> tuple[torch.Tensor, torch.Tensor]:
    """n rays from the origin with camera-frame z = −1 (t is the z-depth)."""
    xy = torch.linspace(-0.5, 0.5, n)
    dirs = torch.stack([xy, -xy, -torch.ones(n)], -1)
    return torch.zeros(n, 3), dirs


def test_one_blob_peaks_at_its_bin():
    code = one_blob(torch.tensor([[0.03, 0.5, 0.97]]), 16).reshape(3, 16)
    assert code.argmax(-1).tolist() == [0, 7, 15] or code.argmax(-1).tolist() == [0, 8, 15]
    assert torch.allclose(code[0, 0], torch.exp(torch.tensor(-0.5 * (0.03 - 1 / 32) ** 2 * 256)))


def test_surface_render_finds_the_plane_exactly():
    o, d = rays(5)
    depth, rgb = surface_render(Plane(2.345), o, d, 0.1, 6.0, 64, 3)
    # ŝ is linear along the ray, so the interpolated crossing is exact
    assert torch.allclose(depth, torch.full((5,), 2.345), atol=1e-5)
    assert torch.allclose(rgb, torch.full((5, 3), 0.25))
    depth, rgb = surface_render(Plane(9.0), o, d, 0.1, 6.0, 64, 3)  # beyond far: no surface
    assert (depth == 0).all() and (rgb == 0).all()


class Slabs(torch.nn.Module):
    """Two 4 cm slabs, around z = −1.5 (only where x > 0) and z = −3: the first surface a ray
    from the origin meets depends on where it goes; colour tells the slabs apart."""

    def forward(self, points):
        z = points[..., 2]
        near = torch.where(points[..., 0] > 0, (z + 1.5).abs() - 0.02, torch.full_like(z, 9.0))
        far = (z + 3.0).abs() - 0.02
        rgb = torch.stack([near < far, near >= far, z < -2], -1).float()
        return torch.minimum(near, far) / TAU, rgb

    def distance(self, points):
        return self(points)[0]


def test_surface_render_stops_each_ray_at_its_first_crossing_as_a_full_search_would():
    o, d = rays(41)
    full = surface_render(Slabs(), o, d, 0.1, 6.0, 96, 7, segment=96)
    for segment in (1, 5, 16):
        depth, rgb = surface_render(Slabs(), o, d, 0.1, 6.0, 96, 7, segment=segment)
        assert torch.equal(depth, full[0]) and torch.equal(rgb, full[1])
    assert (full[0] < 1.6).sum() == 20 and (full[0] > 2.9).sum() == 21  # both slabs are hit


def test_weights_peak_at_the_first_crossing_and_ignore_surfaces_behind():
    t = torch.linspace(0.5, 4.0, 351)[None]
    s = ((2.0 - t) / TAU).clamp(-1, 1)  # a surface at 2 ...
    s = torch.where(t > 3.0, ((t - 3.2) / TAU).clamp(-1, 1), s)  # ... and another behind it
    w = sdf_weights(s, t, TAU)
    assert torch.isclose(w.sum(), torch.tensor(1.0))
    assert abs(float((w * t).sum()) - 2.0) < 0.01
    assert float(w[t > 2.0 + TAU].sum()) == 0.0
    i, found = first_crossing(s)
    assert bool(found[0]) and abs(float(t[0, i[0]]) - 2.0) <= 0.01


def test_losses_vanish_for_the_true_field():
    o, d = rays(8)
    depth = torch.full((8,), 2.0)
    gen = torch.Generator().manual_seed(0)
    t = depth_guided_samples(depth, 0.1, TAU, 32, 11, gen)
    assert (t[:, 1:] >= t[:, :-1]).all() and (t <= 2.0 + TAU + 1e-6).all()
    assert ((t - 2.0).abs() <= TAU).sum(1).min() >= 11  # the band is sampled densely
    # the field of a plane that is exactly the truncated distance to the measured surface
    s = ((depth[:, None] - t) / TAU).clamp(max=1.0)
    losses = rgbd_losses(
        s, torch.full((8, t.shape[1], 3), 0.5), t, torch.full((8, 3), 0.5), depth, TAU
    )
    assert float(losses["sdf"]) == pytest.approx(0.0, abs=1e-10)
    assert float(losses["free"]) == pytest.approx(0.0, abs=1e-10)
    assert float(losses["color"]) == pytest.approx(0.0, abs=1e-10)
    assert float(losses["depth"]) < 1e-4
    wrong = rgbd_losses(
        s + 0.3, torch.zeros(8, t.shape[1], 3), t, torch.full((8, 3), 0.5), depth, TAU
    )
    assert float(wrong["sdf"]) == pytest.approx(0.09, rel=1e-4)
    assert float(wrong["color"]) == pytest.approx(0.25, rel=1e-4)


def tiny_cfg(**kw) -> SDFConfig:
    base = dict(
        name="sdf", kind="sdf", width=16, n_coarse=16, hash_levels=4,
        hash_log2_table=10, hash_base_res=4, hash_max_res=32, geo_features=7, blob_bins=8,
        truncation=TAU, n_surface=8, eval_samples=128, chunk=1024,
    )
    base.update(kw)
    return SDFConfig(**base)


def test_field_learns_a_plane_from_depth():
    """A few hundred steps of the RGB-D losses put the field's surface on a measured plane."""
    torch.manual_seed(0)
    bounds = torch.tensor([[-1.5, -1.5, -2.5], [1.5, 1.5, 0.1]])
    field = build_model(tiny_cfg(), bounds).coarse
    assert torch.equal(field.bounds, bounds)
    opt = torch.optim.Adam(field.parameters(), lr=1e-2)
    gen = torch.Generator().manual_seed(1)
    o, d = rays(256)
    depth = torch.full((256,), 1.7)
    for _ in range(150):
        t = depth_guided_samples(depth, 0.1, TAU, 16, 8, gen)
        s, rgb = field(o[:, None] + t[..., None] * d[:, None])
        losses = rgbd_losses(s, rgb, t, torch.full((256, 3), 0.3), depth, TAU)
        loss = (
            5 * losses["color"] + 0.1 * losses["depth"] + 10 * losses["sdf"] + 10 * losses["free"]
        )
        opt.zero_grad()
        loss.backward()
        opt.step()
    found, rgb = surface_render(field, o[::16], d[::16], 0.1, 3.0, 128, 64)
    assert (found - 1.7).abs().max() < 0.03
    assert (rgb - 0.3).abs().max() < 0.05


def test_distance_alone_is_the_fields_own():
    torch.manual_seed(0)
    field = build_model(tiny_cfg(), torch.tensor([[0.0] * 3, [2.0, 1.0, 1.0]])).coarse
    x = torch.rand(50, 4, 3) * 2
    s, _ = field(x)
    assert torch.equal(field.distance(x), s) and field.distance(x).shape == (50, 4)
    assert torch.allclose(field.sdf(x.reshape(-1, 3)), field.truncation * s.reshape(-1))


def test_sdf_config_is_checked():
    with pytest.raises(ValueError, match="model.bounds"):
        tiny_cfg(bounds=[0, 0, 0, 1, 1])
    with pytest.raises(ValueError, match="model.bounds"):
        tiny_cfg(bounds=[0, 0, 0, 1, -1, 1])
    with pytest.raises(ValueError, match="model.truncation"):
        tiny_cfg(truncation=0.0)
    with pytest.raises(ValueError, match="model.w_free"):
        tiny_cfg(w_free=float("inf"))
    with pytest.raises(ValueError, match="model.n_fine: not a setting of sdf"):
        to_config({"model": {"kind": "sdf", "n_fine": 8}})


def test_stream_online_and_offline():
    stream = FrameStream([(0, 12)], online=True, per_round=5, keyframe_every=5)
    assert stream.rounds_to_receive() == 3
    current, keys = stream.frames(0)
    assert current.tolist() == [0, 1, 2, 3, 4] and keys.tolist() == [0]
    current, keys = stream.frames(2)
    assert current.tolist() == [7, 8, 9, 10, 11] and keys.tolist() == [0, 5, 10]
    assert stream.frames(7)[0].tolist() == [7, 8, 9, 10, 11]  # the stream has ended
    assert [stream.received(k) for k in range(4)] == [5, 10, 12, 12]
    server = FrameStream([(0, 6), (6, 12)], online=True, per_round=2, keyframe_every=3)
    current, keys = server.frames(1)  # each robot's frames arrive at its own pace
    assert current.tolist() == [2, 3, 8, 9] and keys.tolist() == [0, 3, 6, 9]
    offline = FrameStream([(0, 6), (6, 12)], online=False, per_round=2, keyframe_every=3)
    assert offline.frames(0)[0].tolist() == list(range(12)) and offline.received(0) == 12


def test_batcher_draws_only_measured_pixels_of_the_given_frames():
    n, h, w = 4, 6, 5
    depths = np.zeros((n, h, w), np.float32)
    depths[:, :3] = np.arange(1, n + 1, dtype=np.float32)[:, None, None]  # frame f at depth f+1
    views = Views(
        images=np.random.default_rng(0).random((n, h, w, 3), dtype=np.float32),
        poses=np.tile(np.eye(4, dtype=np.float32), (n, 1, 1)),
        focal=5.0, height=h, width=w, near=0.1, far=5.0, names=[f"f{i}" for i in range(n)],
        depths=depths,
    )
    batcher = RGBDBatcher(views, 400, torch.Generator().manual_seed(0))
    batch = batcher.next(np.array([3]), np.array([0, 1]), 0.25)
    assert (batch.depth[:100] == 4).all()
    assert set(batch.depth[100:].tolist()) == {1.0, 2.0}
    assert (batch.depth > 0).all() and (batcher.uniform().depth > 0).all()
