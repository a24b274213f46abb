"""The packed (occupied-samples-only) renderer against the dense one."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from ddnerf.models import FastFieldConfig, NeRFConfig, build_model
from ddnerf.rendering import marching, render
from ddnerf.rendering.marching import packed_composite, segment_exclusive_sum

FAST = FastFieldConfig(
    name="fast", kind="hashgrid", width=16, dir_freqs=2, n_coarse=32,
    hash_levels=4, hash_log2_table=10, hash_base_res=4, hash_max_res=32, geo_features=7,
    bound=1.0, occ_resolution=8, occ_threshold=0.5, occ_every=4,
)


def passes(model, white: bool, train: bool, gen=None) -> dict:  # noqa: ANN001
    """``render_rays``' keyword arguments of the fast field's one pass over [0.5, 4.5]."""
    return {
        "field": model.coarse, "near": 0.5, "far": 4.5, "n_samples": FAST.n_coarse,
        "perturb": train, "white_background": white, "generator": gen,
    }


def trained_like_model(seed: int = 0, contract: bool = False):
    """A fast model with large random tables (varied σ) and a grid that skips the box outside
    a ball of radius 0.7 (of its own coordinates: contracted ones when it contracts)."""
    torch.manual_seed(seed)
    model = build_model(FAST, contract=contract)
    field = model.coarse
    with torch.no_grad():
        field.grid.table.uniform_(-1.0, 1.0)
    field.occupancy.update(lambda p: 2.0 * (p.norm(dim=-1) < 0.7), jitter=False)
    share = field.occupancy.fraction()
    assert 0.05 < share < 0.95, share
    return model


def rays(n: int, seed: int = 1) -> tuple[torch.Tensor, torch.Tensor]:
    gen = torch.Generator().manual_seed(seed)
    origins = torch.randn(n, 3, generator=gen)
    origins = 2.5 * origins / origins.norm(dim=-1, keepdim=True)
    target = 0.3 * torch.randn(n, 3, generator=gen)
    return origins, target - origins


def both(model, train: bool, white: bool) -> tuple[dict, dict]:  # noqa: ANN001
    """render_rays (packed) and the dense path, from the same generator state."""
    origins, dirs = rays(64)
    out = {}
    for name, applies in (("packed", True), ("dense", False)):
        gen = torch.Generator().manual_seed(7)
        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(render, "marching_applies", lambda *a, applies=applies: applies)
            out[name] = render.render_rays(origins, dirs, **passes(model, white, train, gen))
    return out["packed"], out["dense"]


def test_segment_exclusive_sum_by_hand() -> None:
    values = torch.tensor([1.0, 2.0, 3.0, 4.0, 5.0, 6.0])
    ray = torch.tensor([0, 0, 0, 2, 2, 3])
    expected = torch.tensor([0.0, 1.0, 3.0, 0.0, 4.0, 0.0])
    assert torch.equal(segment_exclusive_sum(values, ray, 5), expected)


def test_packed_composite_by_hand() -> None:
    # One ray, two samples with τ = ln 2 each: w = (1/2, 1/4); a second ray with no samples.
    sigma = torch.tensor([1.0, 2.0])
    delta = torch.log(torch.tensor(2.0)) * torch.tensor([1.0, 0.5])
    rgb = torch.tensor([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    t = torch.tensor([1.0, 2.0])
    out = packed_composite(sigma, rgb, t, delta, torch.tensor([0, 0]), 2, white_background=True)
    torch.testing.assert_close(out["acc"], torch.tensor([0.75, 0.0]))
    torch.testing.assert_close(out["depth"], torch.tensor([1.0, 0.0]))
    torch.testing.assert_close(out["rgb"], torch.tensor([[0.75, 0.5, 0.25], [1.0, 1.0, 1.0]]))


@pytest.mark.parametrize(
    ("train", "white", "contract"), [(True, True, False), (False, False, False), (True, True, True)]
)
def test_packed_equals_dense(train: bool, white: bool, contract: bool) -> None:
    model = trained_like_model(contract=contract)
    packed, dense = both(model, train, white)
    assert set(packed) == {"rgb", "depth", "acc"} == set(dense)
    if not contract:  # rays both through and past matter (contracted, none passes it all)
        assert dense["acc"].min() < 0.5 < dense["acc"].max()
    for key in packed:
        torch.testing.assert_close(packed[key], dense[key], rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("contract", [False, True])
def test_packed_gradients_equal_dense(contract: bool) -> None:
    model = trained_like_model(seed=3, contract=contract)
    grads = []
    for out in both(model, True, True):
        model.zero_grad()
        (out["rgb"] - 0.5).square().mean().backward()
        grads.append([p.grad.clone() for p in model.parameters()])
    for packed, dense in zip(*grads):
        torch.testing.assert_close(packed, dense, rtol=1e-4, atol=1e-7)


def test_early_stopping_drops_only_hidden_samples() -> None:
    model = trained_like_model(seed=5)
    origins, dirs = rays(64)
    full = marching.render_marched(model.coarse, origins, dirs, 32, 0.5, 4.5, True, False)
    stopped = marching.render_marched(
        model.coarse, origins, dirs, 32, 0.5, 4.5, True, False, stop_below=1e-4
    )
    for key in ("rgb", "acc"):  # dropped samples carry weight below T < 1e-4 each
        torch.testing.assert_close(stopped[key], full[key], rtol=0, atol=32 * 1e-4)


def test_dense_path_where_packing_does_not_apply() -> None:
    field = build_model(FAST).coarse
    assert marching.marching_applies(field, 0, 0.0)
    assert not marching.marching_applies(field, 0, 0.1)  # density noise reaches skipped ones
    assert not marching.marching_applies(field, 16, 0.0)
    field.march = False
    assert not marching.marching_applies(field, 0, 0.0)
    nerf = build_model(dataclasses.replace(NeRFConfig(), fine=False, n_fine=0)).coarse
    assert not marching.marching_applies(nerf, 0, 0.0)


def test_no_occupied_sample_renders_the_background() -> None:
    model = trained_like_model()
    model.coarse.occupancy.density.zero_()  # every cell at the cut-off 0: all skipped
    model.coarse.occupancy.cutoff.zero_()
    origins, dirs = rays(8)
    out = render.render_rays(origins, dirs, **passes(model, True, True))
    assert torch.equal(out["rgb"], torch.ones(8, 3)) and torch.equal(out["acc"], torch.zeros(8))


def test_the_fields_stop_below_turns_on_early_stopping(monkeypatch) -> None:
    """``model.stop_below`` reaches the renderer: the gradient-free pass runs, and the colour
    moves by less than the dropped samples' bound."""
    model = trained_like_model(seed=5)
    calls = []
    real = marching.visible
    monkeypatch.setattr(marching, "visible", lambda *a: calls.append(1) or real(*a))
    origins, dirs = rays(64)
    full = render.render_rays(origins, dirs, **passes(model, True, False))
    assert not calls
    model.coarse.stop_below = 1e-3
    stopped = render.render_rays(origins, dirs, **passes(model, True, False))
    assert calls
    torch.testing.assert_close(stopped["rgb"], full["rgb"], rtol=0, atol=32 * 1e-3)
    field = build_model(dataclasses.replace(FAST, stop_below=1e-3)).coarse
    assert field.stop_below == 1e-3
    with pytest.raises(ValueError, match="model.stop_below"):
        dataclasses.replace(FAST, stop_below=1.0)
