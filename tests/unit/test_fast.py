"""The fast field: occupancy grid (empty-space skipping) and the hash-grid field around it."""

from __future__ import annotations

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from ddnerf.config import to_config
from ddnerf.models import FastField, FastFieldConfig, build_model, density_layers
from ddnerf.models.occupancy import OccupancyGrid
from ddnerf.rendering import render_rays

FAST = FastFieldConfig(
    name="fast", kind="hashgrid", width=16, dir_freqs=2, n_coarse=32,
    hash_levels=4, hash_log2_table=10, hash_base_res=4, hash_max_res=32, geo_features=7,
    bound=1.0, occ_resolution=8, occ_threshold=0.5, occ_every=4,
)


def cell_field(grid: OccupancyGrid, table: torch.Tensor):
    """A density that is constant on each cell of ``grid``: σ(x) = table[cell(x)], 0 outside."""

    def density(points: torch.Tensor) -> torch.Tensor:
        return torch.where(grid.inside(points), table[grid.cell_index(points)], 0.0)

    return density


def test_cell_index_and_centres_by_hand():
    grid = OccupancyGrid(resolution=2, threshold=0.1)
    # cells of side 1: (−0.5, −0.5, −0.5) is cell (0,0,0) = 0; (0.5, −0.5, 0.5) is x=1, z=1 → 5
    pts = torch.tensor([[-0.5, -0.5, -0.5], [0.5, -0.5, 0.5], [0.99, 0.99, 0.99]])
    assert grid.cell_index(pts).tolist() == [0, 5, 7]
    assert torch.equal(grid.cell_index(grid.cell_centers()), torch.arange(8))
    assert grid.inside(torch.tensor([[0.0, 0.0, 1.0], [0.0, 0.0, 0.999]])).tolist() == [False, True]


def test_every_cell_is_occupied_until_the_first_update():
    grid = OccupancyGrid(resolution=4, threshold=0.5)
    pts = torch.rand(100, 3) * 2 - 1
    assert grid.occupied(pts).all() and grid.fraction() == 1.0
    assert not grid.occupied(torch.tensor([[0.0, 1.5, 0.0]])).any()  # outside the box


@settings(max_examples=40, deadline=None, derandomize=True)
@given(
    seed=st.integers(0, 2**16),
    threshold=st.floats(0.01, 2.0),
    decay=st.floats(0.5, 1.0),
    updates=st.integers(1, 4),
)
def test_a_sample_denser_than_the_threshold_is_never_skipped(seed, threshold, decay, updates):
    """For fields constant per cell, whatever the history of updates: σ(x) > threshold means
    the sample at x is kept."""
    gen = torch.Generator().manual_seed(seed)
    grid = OccupancyGrid(resolution=6, threshold=threshold, decay=decay)
    for _ in range(updates):  # the field changes between updates (training goes on)
        empty = torch.rand(6**3, generator=gen) < 0.7
        table = torch.where(empty, 0.0, torch.rand(6**3, generator=gen) * 3)
        grid.update(cell_field(grid, table))
    pts = torch.rand(4000, 3, generator=gen) * 2.2 - 1.1
    dense = cell_field(grid, table)(pts) > threshold
    assert grid.occupied(pts)[dense].all()
    # and it does skip: cells empty in every update are skipped
    assert grid.fraction() < 1.0


def test_estimate_is_the_decayed_max():
    grid = OccupancyGrid(resolution=1, threshold=0.5, decay=0.5)
    for value, expected in ((4.0, 4.0), (1.0, 2.0), (0.1, 1.0), (0.1, 0.5), (3.0, 3.0)):
        grid.update(lambda p, v=value: torch.full((p.shape[0],), v))
        assert float(grid.density[0]) == pytest.approx(expected)
    grid.update(lambda p: torch.zeros(p.shape[0]))  # 1.5
    grid.update(lambda p: torch.zeros(p.shape[0]))  # 0.75
    grid.update(lambda p: torch.zeros(p.shape[0]))  # 0.375: now empty
    assert not grid.occupied(torch.zeros(1, 3)).any()


def test_step_updates_every_n_steps():
    grid = OccupancyGrid(resolution=2, threshold=0.5, every=3)
    calls = [grid.step(lambda p: torch.zeros(p.shape[0])) for _ in range(7)]
    assert calls == [True, False, False, True, False, False, True]
    assert int(grid.updates) == 3


def test_skipping_changes_nothing_where_the_density_is_zero():
    """Rendering with the grid equals rendering with every sample evaluated, when the field is
    exactly 0 in the cells the grid skips."""
    torch.manual_seed(0)
    model = build_model(FAST)
    field: FastField = model.coarse
    grid = field.occupancy
    # a field whose density is zero outside a ball: mask the network's density per cell
    centres = grid.cell_centers()
    solid = centres.norm(dim=-1) < 0.5
    net_density = field.features

    def masked(points):
        sigma, geo = net_density(points)
        return sigma * solid[grid.cell_index(points)].float(), geo

    field.features = masked
    grid.update(field.density)
    assert 0 < grid.fraction() < 0.5
    origins = torch.tensor([[0.0, 0.0, -3.0]]).repeat(64, 1)
    dirs = torch.nn.functional.normalize(
        torch.randn(64, 3) * 0.2 + torch.tensor([0, 0, 1.0]), dim=-1
    )
    rendering = {"field": model.coarse, "near": 1.0, "far": 5.0, "n_samples": FAST.n_coarse}
    with_grid = render_rays(origins, dirs, **rendering, white_background=True)
    grid.density.fill_(float("inf"))  # everything occupied: every sample evaluated
    without = render_rays(origins, dirs, **rendering, white_background=True)
    torch.testing.assert_close(with_grid["rgb"], without["rgb"], atol=1e-6, rtol=0)
    torch.testing.assert_close(with_grid["depth"], without["depth"], atol=1e-5, rtol=0)


def test_fast_field_shapes_gradients_and_skipped_samples():
    torch.manual_seed(0)
    field = build_model(FAST).coarse
    pts = torch.rand(2, 50, 3) * 2.4 - 1.2  # some outside the box
    dirs = torch.randn(2, 50, 3)
    rgb, sigma = field(pts, dirs)
    assert rgb.shape == (2, 50, 3) and sigma.shape == (2, 50)
    outside = (pts.abs() >= 1.0).any(-1)
    assert (sigma[outside] == 0).all() and (sigma[~outside] > 0).all()
    (rgb.sum() + sigma.sum()).backward()
    assert field.grid.table.grad.abs().sum() > 0  # the tables learn
    assert all(p.grad is not None for p in field.density_net.parameters())


def test_density_layers_of_the_fast_field():
    layers = density_layers(build_model(FAST))
    assert list(layers) == ["coarse.grid", "coarse.0", "coarse.1"]


def test_model_config_checks_the_hashgrid_fields():
    with pytest.raises(ValueError, match="model.n_fine: not a setting of hashgrid"):
        to_config({"model": {"kind": "hashgrid", "n_fine": 64}})
    with pytest.raises(ValueError, match="model.kind='grid' is unknown; valid: hashgrid, nerf"):
        to_config({"model": {"kind": "grid"}})
    with pytest.raises(ValueError, match="model.hash_max_res"):
        FastFieldConfig(hash_base_res=64, hash_max_res=32)
    with pytest.raises(ValueError, match="model.occ_decay"):
        FastFieldConfig(occ_decay=0.0)
