"""Tests of ray sampling and volume rendering against hand-computed and closed-form values."""

import math

import pytest
import torch
from torch import Tensor, nn

from ddnerf.models import NeRF, NeRFConfig, build_model
from ddnerf.rendering import (
    accumulation,
    alphas,
    composite,
    deltas,
    expected_depth,
    importance_samples,
    over_background,
    points_along_rays,
    render_image,
    render_rays,
    sample_pdf,
    stratified_samples,
    transmittance,
    weights_from_density,
)

# One ray, three samples at t = (1, 1.5, 2) along d = (1, 0, 0), σ = (1, 2, 0):
#   δ = (0.5, 0.5, 1e10)
#   α = 1 − exp(−σ δ)   = (1 − e^−0.5, 1 − e^−1, 0)      = (0.393469, 0.632121, 0)
#   T = Π_{j<i} (1 − α_j) = (1, e^−0.5, e^−1.5)          = (1, 0.606531, 0.223130)
#   w = T α              = (0.393469, e^−0.5 − e^−1.5, 0) = (0.393469, 0.383401, 0)
#   colours red, green, blue -> Ĉ = (0.393469, 0.383401, 0)
#   depth = 0.393469·1 + 0.383401·1.5 = 0.968571, acc = 1 − e^−1.5 = 0.776870
#   on white: Ĉ + (1 − acc) = (0.616599, 0.606531, 0.223130)
SIGMA = torch.tensor([[1.0, 2.0, 0.0]])
T_VALS = torch.tensor([[1.0, 1.5, 2.0]])
DIRS = torch.tensor([[1.0, 0.0, 0.0]])
COLOURS = torch.eye(3)[None]  # [1, 3 samples, 3 channels]
W_HAND = torch.tensor([[0.393469, 0.383401, 0.0]])


def close(actual: Tensor, expected: Tensor | list, atol: float = 1e-6) -> None:
    torch.testing.assert_close(
        actual, torch.as_tensor(expected, dtype=actual.dtype), atol=atol, rtol=0
    )


def test_hand_computed_deltas_alphas_transmittance_weights() -> None:
    delta = deltas(T_VALS, DIRS)
    close(delta, [[0.5, 0.5, 1e10]])
    alpha = alphas(SIGMA, delta)
    close(alpha, [[0.393469, 0.632121, 0.0]])
    close(transmittance(alpha), [[1.0, 0.606531, 0.223130]])
    close(weights_from_density(SIGMA, T_VALS, DIRS), W_HAND)


def test_deltas_scale_with_direction_norm() -> None:
    # Same metric segments with d twice as long and t halved.
    w = weights_from_density(SIGMA, T_VALS / 2, torch.tensor([[0.0, 0.0, 2.0]]))
    close(w, W_HAND)


def test_hand_computed_composite_depth_acc_and_white_background() -> None:
    w = weights_from_density(SIGMA, T_VALS, DIRS)
    rgb = composite(w, COLOURS)
    close(rgb, [[0.393469, 0.383401, 0.0]])
    close(expected_depth(w, T_VALS), [0.968571])
    acc = accumulation(w)
    close(acc, [0.776870])
    close(over_background(rgb, acc, 1.0), [[0.616599, 0.606531, 0.223130]])


def test_gradcheck_weights_and_composite() -> None:
    gen = torch.Generator().manual_seed(0)
    t = torch.sort(torch.rand(2, 5, generator=gen, dtype=torch.float64) * 4 + 2, dim=-1).values
    dirs = torch.randn(2, 3, generator=gen, dtype=torch.float64)
    sigma = (torch.rand(2, 5, generator=gen, dtype=torch.float64) + 0.1).requires_grad_()
    colours = torch.rand(2, 5, 3, generator=gen, dtype=torch.float64).requires_grad_()

    def render(sigma: Tensor, colours: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        w = weights_from_density(sigma, t, dirs)
        return composite(w, colours), expected_depth(w, t), accumulation(w)

    assert torch.autograd.gradcheck(render, (sigma, colours))


def test_sample_pdf_hand_values() -> None:
    # Bins [0, 1] and [1, 2] with weights 1 and 3: CDF = (0, 0.25, 1).
    # u = (0.125, 0.375, 0.625, 0.875) -> t = 0.125/0.25, 1 + 0.125/0.75, 1 + 0.375/0.75,
    # 1 + 0.625/0.75 = (0.5, 1.166667, 1.5, 1.833333).
    t = sample_pdf(torch.tensor([[0.0, 1.0, 2.0]]), torch.tensor([[1.0, 3.0]]), 4, True)
    close(t, [[0.5, 7 / 6, 1.5, 11 / 6]], atol=1e-6)


@pytest.mark.parametrize("deterministic", [True, False])
def test_sample_pdf_all_weight_in_one_bin(deterministic: bool) -> None:
    bins = torch.linspace(2.0, 6.0, 9).expand(3, 9)
    weights = torch.zeros(3, 8)
    hot = torch.tensor([0, 3, 7])
    weights[torch.arange(3), hot] = 0.7
    gen = torch.Generator().manual_seed(1)
    t = sample_pdf(bins, weights, 200, deterministic, gen)
    lo, hi = bins[0, hot][:, None], bins[0, hot + 1][:, None]
    assert bool(((t >= lo) & (t <= hi)).all())


def test_sample_pdf_deterministic_is_monotone() -> None:
    gen = torch.Generator().manual_seed(2)
    bins = torch.sort(torch.rand(4, 11, generator=gen), dim=-1).values
    weights = torch.rand(4, 10, generator=gen) * (torch.rand(4, 10, generator=gen) > 0.5)
    t = sample_pdf(bins, weights, 64, True)
    assert bool((t[:, 1:] >= t[:, :-1]).all())
    assert bool(((t >= bins[:, :1]) & (t <= bins[:, -1:])).all())


def test_sample_pdf_uniform_weights_give_uniform_quantiles() -> None:
    bins = torch.linspace(2.0, 6.0, 17).expand(2, 17)
    k = 40
    quantiles = 2.0 + 4.0 * (torch.arange(k) + 0.5) / k
    close(sample_pdf(bins, torch.ones(2, 16), k, True), quantiles.expand(2, k), atol=1e-5)
    # All-zero weights fall back to the uniform pdf.
    close(sample_pdf(bins, torch.zeros(2, 16), k, True), quantiles.expand(2, k), atol=1e-5)
    # Random u: sorted samples stay within a Kolmogorov-Smirnov-sized band of the quantiles.
    n = 4000
    gen = torch.Generator().manual_seed(3)
    t = torch.sort(sample_pdf(bins[:1], torch.ones(1, 16), n, False, gen)).values
    ideal = 2.0 + 4.0 * (torch.arange(n) + 0.5) / n
    assert float((t - ideal).abs().max()) < 4.0 * 2.0 / math.sqrt(n)


def test_sample_pdf_is_detached_and_reproducible() -> None:
    bins = torch.linspace(0.0, 1.0, 5).expand(2, 5)
    weights = torch.rand(2, 4, requires_grad=True)
    a = sample_pdf(bins, weights, 8, False, torch.Generator().manual_seed(4))
    b = sample_pdf(bins, weights, 8, False, torch.Generator().manual_seed(4))
    assert not a.requires_grad
    assert torch.equal(a, b)


def test_stratified_midpoints_when_not_perturbed() -> None:
    # near 2, far 6, 8 strata of width 0.5: midpoints 2.25, 2.75, ..., 5.75.
    t = stratified_samples(2.0, 6.0, 8, n_rays=3, perturb=False)
    close(t, (2.25 + 0.5 * torch.arange(8)).expand(3, 8))


def test_stratified_one_sample_per_stratum_when_perturbed() -> None:
    gen = torch.Generator().manual_seed(5)
    t = stratified_samples(2.0, 6.0, 8, n_rays=50, perturb=True, generator=gen)
    assert t.shape == (50, 8)
    assert bool(((t >= 2.0) & (t <= 6.0)).all())
    assert bool((t[:, 1:] >= t[:, :-1]).all())
    stratum = torch.floor((t - 2.0) / 0.5).long()
    assert torch.equal(stratum, torch.arange(8).expand(50, 8))
    # Jitter actually moves samples off the midpoints, and the generator makes it repeatable.
    assert float((t - stratified_samples(2.0, 6.0, 8, n_rays=50)).abs().mean()) > 0.05
    again = stratified_samples(
        2.0, 6.0, 8, n_rays=50, perturb=True, generator=torch.Generator().manual_seed(5)
    )
    assert torch.equal(t, again)


def test_points_along_rays() -> None:
    o = torch.tensor([[1.0, 2.0, 3.0]])
    d = torch.tensor([[0.0, 0.0, 2.0]])
    close(points_along_rays(o, d, torch.tensor([[0.0, 1.5]])), [[[1.0, 2.0, 3.0], [1.0, 2.0, 6.0]]])


def test_importance_samples_surround_the_heavy_coarse_sample() -> None:
    # Coarse t = 2.25, 2.75, ..., 5.75; all weight on t_3 = 3.75 -> fine samples lie in the
    # bin between the neighbouring midpoints, [3.5, 4.0].
    t = stratified_samples(2.0, 6.0, 8, n_rays=2, perturb=False)
    weights = torch.zeros(2, 8)
    weights[:, 3] = 1.0
    for deterministic in (True, False):
        fine = importance_samples(t, weights, 16, deterministic, torch.Generator().manual_seed(0))
        assert bool(((fine >= 3.5) & (fine <= 4.0)).all())


class SlabField(nn.Module):
    """Constant colour; density `sigma` for x-coordinates in [lo, hi], zero elsewhere."""

    def __init__(self, sigma: float, lo: float, hi: float, colour: tuple[float, float, float]):
        super().__init__()
        self.sigma, self.lo, self.hi = sigma, lo, hi
        self.register_buffer("colour", torch.tensor(colour))

    def forward(self, points: Tensor, dirs: Tensor) -> tuple[Tensor, Tensor]:
        x = points[..., 0]
        inside = (x >= self.lo) & (x <= self.hi)
        sigma = torch.where(inside, torch.full_like(x, self.sigma), torch.zeros_like(x))
        return self.colour.expand(*x.shape, 3), sigma


# Rays o = 0, d = (0.5, 0, 0), t in [2, 6]; density 0.7 for t in [3, 5] (x in [1.5, 2.5]).
# With 64 midpoint samples (step 1/16) exactly 32 lie in the slab, each with δ = 0.5/16,
# so Σ σ δ = 0.7·2·0.5 = 0.7 and acc = 1 − e^−0.7 = 0.503415.
SLAB = dict(sigma=0.7, lo=1.5, hi=2.5, colour=(0.2, 0.4, 0.6))
ACC_SLAB = 1.0 - math.exp(-0.7)


def slab_rays(n: int = 3) -> tuple[Tensor, Tensor]:
    return torch.zeros(n, 3), torch.tensor([0.5, 0.0, 0.0]).expand(n, 3)


def test_render_rays_slab_closed_form_coarse_only() -> None:
    o, d = slab_rays()
    slab = {"field": SlabField(**SLAB), "near": 2.0, "far": 6.0, "n_samples": 64}
    out = render_rays(o, d, **slab)
    assert set(out) == {"rgb", "depth", "acc"}
    close(out["acc"], [ACC_SLAB] * 3, atol=1e-5)
    close(out["rgb"], torch.tensor(SLAB["colour"]).expand(3, 3) * ACC_SLAB, atol=1e-5)
    # Depth: geometric weights w_k = e^{−kq}(1 − e^{−q}), q = 0.7/32, at t_k = 3 + (k + 1/2)/16.
    q = 0.7 / 32
    depth = sum(math.exp(-k * q) * (1 - math.exp(-q)) * (3 + (k + 0.5) / 16) for k in range(32))
    close(out["depth"], [depth] * 3, atol=1e-4)
    white = render_rays(o, d, **slab, white_background=True)
    close(white["rgb"], out["rgb"] + (1.0 - ACC_SLAB), atol=1e-5)


def test_render_rays_hierarchical_pass_with_reused_coarse_field() -> None:
    o, d = slab_rays()
    out = render_rays(
        o, d, field=SlabField(**SLAB), near=2.0, far=6.0, n_samples=64, n_importance=64,
        white_background=True,
    )
    assert set(out) == {"rgb", "depth", "acc", "rgb_coarse"}
    coarse_rgb = torch.tensor(SLAB["colour"]) * ACC_SLAB + (1.0 - ACC_SLAB)
    close(out["rgb_coarse"], coarse_rgb.expand(3, 3), atol=1e-5)
    # Fine samples fall in [3, 5], so the slab's sampled length is 2 up to half a coarse step.
    close(out["acc"], [ACC_SLAB] * 3, atol=0.01)
    assert bool(((out["depth"] / out["acc"] > 3.0) & (out["depth"] / out["acc"] < 5.0)).all())


def test_render_rays_constant_density_is_opaque() -> None:
    # σ > 0 at the last sample, whose δ = 1e10, so every ray ends fully opaque: acc = 1, Ĉ = c.
    field = SlabField(sigma=0.3, lo=-100.0, hi=100.0, colour=(0.1, 0.5, 0.9))
    o, d = slab_rays(2)
    out = render_rays(o, d, field=field, near=2.0, far=6.0, n_samples=16, white_background=True)
    close(out["acc"], [1.0, 1.0])
    close(out["rgb"], torch.tensor([[0.1, 0.5, 0.9]] * 2))


def tiny_cfg(**overrides) -> NeRFConfig:
    base = dict(depth=2, width=16, pos_freqs=3, dir_freqs=2, n_coarse=8, n_fine=8, chunk=7)
    return NeRFConfig(**{**base, **overrides})


def passes(model: NeRF, cfg: NeRFConfig, near: float, far: float) -> dict:
    """``render_rays``' fields and sample counts of a coarse + fine NeRF."""
    return {
        "field": model.coarse, "fine_field": model.fine, "near": near, "far": far,
        "n_samples": cfg.n_coarse, "n_importance": cfg.n_fine,
    }


def test_render_rays_train_randomness_comes_from_generator() -> None:
    torch.manual_seed(0)
    cfg = tiny_cfg(raw_noise_std=1.0)
    model = build_model(cfg)
    o, d = torch.randn(5, 3), torch.randn(5, 3)

    def run(seed: int, train: bool) -> Tensor:
        gen = torch.Generator().manual_seed(seed)
        noise = cfg.raw_noise_std if train else 0.0
        rendering = passes(model, cfg, 2.0, 6.0) | {"perturb": train, "noise_std": noise}
        return render_rays(o, d, **rendering, generator=gen)["rgb"]

    assert torch.equal(run(1, True), run(1, True))
    assert not torch.allclose(run(1, True), run(2, True))
    assert torch.equal(run(1, False), run(2, False))


def test_render_rays_gradients_reach_both_networks() -> None:
    torch.manual_seed(1)
    cfg = tiny_cfg()
    model = build_model(cfg)
    o, d = torch.zeros(6, 3), torch.randn(6, 3)
    gen = torch.Generator().manual_seed(0)
    rendering = passes(model, cfg, 0.5, 2.0) | {"perturb": True, "white_background": True}
    out = render_rays(o, d, **rendering, generator=gen)
    (out["rgb"].sum() + out["rgb_coarse"].sum()).backward()
    assert model.fine is not None
    assert float(model.coarse.rgb_head.weight.grad.abs().sum()) > 0
    assert float(model.fine.rgb_head.weight.grad.abs().sum()) > 0


def test_render_image_matches_render_rays_in_chunks() -> None:
    torch.manual_seed(2)
    cfg = tiny_cfg(chunk=7)  # 20 rays -> chunks of 7, 7, 6
    model = build_model(cfg)
    origins, dirs = torch.randn(4, 5, 3), torch.randn(4, 5, 3)
    rendering = passes(model, cfg, 2.0, 6.0) | {"white_background": True}
    image = render_image(origins, dirs, chunk=cfg.chunk, **rendering)
    flat = render_rays(origins.reshape(-1, 3), dirs.reshape(-1, 3), **rendering)
    assert image["rgb"].shape == (4, 5, 3) and image["depth"].shape == (4, 5)
    assert set(image) == {"rgb", "depth", "acc", "rgb_coarse"}
    assert not image["rgb"].requires_grad
    for key, value in flat.items():
        torch.testing.assert_close(image[key], value.detach().reshape(image[key].shape))
