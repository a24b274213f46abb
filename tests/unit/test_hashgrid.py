"""Tests of the multi-resolution hash-grid encoding against independent references."""

import re

import pytest
import torch
import torch.nn.functional as F
from torch.func import functional_call

from ddnerf.models.hashgrid import HashGrid, grid_bytes

PRIMES = (1, 2654435761, 805459861)


def reference_hash(vertex: torch.Tensor, size: int) -> torch.Tensor:
    """(x · 1 ⊕ y · 2654435761 ⊕ z · 805459861) mod T in int64, straight from the paper."""
    v = vertex.long()
    return ((v[..., 0] * PRIMES[0]) ^ (v[..., 1] * PRIMES[1]) ^ (v[..., 2] * PRIMES[2])) % size


def level_slice(grid: HashGrid, level: int) -> torch.Tensor:
    start = grid.offsets[level]
    return grid.table[start : start + grid.table_sizes[level]]


def dense_reference(grid: HashGrid, level: int, x: torch.Tensor) -> torch.Tensor:
    """Trilinear interpolation of level `level`'s lattice by grid_sample: [P, F]."""
    side = grid.resolutions[level] + 1
    # Row i = x + side (y + side z): a [z, y, x, F] array, i.e. grid_sample's [D, H, W].
    volume = level_slice(grid, level).reshape(side, side, side, -1).permute(3, 0, 1, 2)
    coords = (2 * x - 1).view(1, 1, 1, -1, 3)  # last axis (x, y, z) -> (W, H, D)
    out = F.grid_sample(volume[None], coords, mode="bilinear", align_corners=True)
    return out.view(grid.features, -1).t()


def test_resolutions_and_table_sizes_by_hand() -> None:
    # b = exp((ln 32 − ln 4) / 3) = 2: N_l = 4, 8, 16, 32; (N_l + 1)^3 = 125, 729, 4913, 35937,
    # so with 2^9 = 512 rows only level 0 is dense.
    grid = HashGrid(levels=4, features=3, log2_table=9, base_res=4, max_res=32)
    assert grid.resolutions == [4, 8, 16, 32]
    assert grid.table_sizes == [125, 512, 512, 512]
    assert grid.offsets == [0, 125, 637, 1149]
    assert HashGrid(levels=1, base_res=5, max_res=99).resolutions == [5]
    # b = 16: the top level is exactly max_res although 1 · 16.000000000000004^1 may round down.
    assert HashGrid(levels=2, base_res=1, max_res=16).resolutions == [1, 16]


def test_parameter_count_and_grid_bytes() -> None:
    grid = HashGrid(levels=4, features=3, log2_table=9, base_res=4, max_res=32)
    params = list(grid.parameters())
    assert len(params) == 1 and params[0].shape == (125 + 3 * 512, 3)
    assert grid.out_dim == 12
    assert grid_bytes(4, 3, 9, 4, 32) == 4 * 3 * (125 + 3 * 512)
    assert grid.table.abs().max() <= grid.init_scale


def test_output_shape_and_level_major_order() -> None:
    grid = HashGrid(levels=3, features=2, log2_table=8, base_res=2, max_res=8)
    with torch.no_grad():
        grid.table.zero_()
        level_slice(grid, 1)[:, 0] = 1.0
        level_slice(grid, 1)[:, 1] = 2.0
    out = grid(torch.rand(50, 3))
    # The 8 weights sum to 1, so a constant level interpolates to that constant.
    expected = torch.tensor([0.0, 0.0, 1.0, 2.0, 0.0, 0.0]).expand(50, 6)
    assert out.shape == (50, 6)
    torch.testing.assert_close(out, expected, atol=1e-6, rtol=0)


def test_dense_levels_match_grid_sample() -> None:
    # N_l = 3, 6, 12, 24; with 2^12 rows the first three lattices (64, 343, 2197 points) are dense.
    torch.manual_seed(0)
    grid = HashGrid(levels=4, features=3, log2_table=12, base_res=3, max_res=24, init_scale=1.0)
    assert grid.dense == [True, True, True, False]
    x = torch.cat((torch.rand(500, 3), torch.tensor([[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]])))
    out = grid(x).view(-1, 4, 3)
    with torch.no_grad():
        for level in range(3):
            expected = dense_reference(grid, level, x)
            torch.testing.assert_close(out[:, level], expected, atol=1e-6, rtol=0)


def test_vertex_and_cell_centre_by_hand() -> None:
    # One dense level, N = 2: 27 lattice points, row i = x + 3 y + 9 z holds (i, i^2).
    grid = HashGrid(levels=1, features=2, log2_table=6, base_res=2, max_res=2)
    rows = torch.arange(27.0)
    with torch.no_grad():
        grid.table.copy_(torch.stack((rows, rows**2), 1))
    # Vertex (1, 1, 2) = x · 2 for x = (0.5, 0.5, 1): row 1 + 3 + 18 = 22 -> (22, 484).
    # Centre of cell (0, 0, 0): rows 0, 1, 3, 4, 9, 10, 12, 13 -> mean 52 / 8 = 6.5 and
    # mean of squares (0 + 1 + 9 + 16 + 81 + 100 + 144 + 169) / 8 = 520 / 8 = 65.
    out = grid(torch.tensor([[0.5, 0.5, 1.0], [0.25, 0.25, 0.25]]))
    torch.testing.assert_close(out, torch.tensor([[22.0, 484.0], [6.5, 65.0]]))


def test_hashed_rows_follow_the_paper_hash() -> None:
    torch.manual_seed(1)
    grid = HashGrid(levels=4, features=2, log2_table=9, base_res=4, max_res=32)
    x = torch.rand(2000, 3)
    for level in (1, 2, 3):
        res, size = grid.resolutions[level], grid.table_sizes[level]
        rows = grid.corner_indices(x, level)  # [N, 8], corner 4 c_z + 2 c_y + c_x
        bits = torch.tensor([[k & 1, (k >> 1) & 1, k >> 2] for k in range(8)])  # (c_x, c_y, c_z)
        cell = (x * res).floor().clamp_max(res - 1).long()
        expected = reference_hash(cell[:, None, :] + bits, size)
        assert rows.min() >= 0 and rows.max() < size
        assert torch.equal(rows, expected)


def test_hashed_vertex_returns_its_row() -> None:
    grid = HashGrid(levels=1, features=2, log2_table=6, base_res=8, max_res=8, init_scale=1.0)
    assert grid.table_sizes == [64] and grid.dense == [False]
    # Vertex (1, 2, 3): (1 ⊕ 2 · 2654435761 ⊕ 3 · 805459861) mod 64, with Python integers.
    row = (1 ^ (2 * 2654435761) ^ (3 * 805459861)) % 64
    out = grid(torch.tensor([[1 / 8, 2 / 8, 3 / 8]]))
    torch.testing.assert_close(out[0], grid.table[row].detach())


def test_points_in_one_cell_share_corners() -> None:
    grid = HashGrid(levels=3, features=2, log2_table=8, base_res=4, max_res=16)
    # Both points lie in cell (1, 2, 3) at N = 4 ... (4, 9, 13) at N = 16, away from faces.
    # The third point is in the neighbouring cell along x at every level (0.8, 1.6, 3.2).
    x = torch.tensor([[0.27, 0.58, 0.83], [0.30, 0.61, 0.86], [0.20, 0.58, 0.83]])
    assert grid.dense == [True, False, False]
    for level in range(3):
        rows = grid.corner_indices(x, level)
        assert torch.equal(rows[0], rows[1])
        assert not torch.equal(rows[0], rows[2])
        assert len(set(rows[0].tolist())) == 8


def test_large_tables_hash_in_int64() -> None:
    # (1024 + 1) · 2^22 > 2^31, so c_y · (2654435761 mod 2^22) = 1021 · 3635633 would overflow
    # int32; the grid switches to int64 and still matches the paper's hash.
    grid = HashGrid(levels=1, features=1, log2_table=22, base_res=1024, max_res=1024)
    assert grid.mults.dtype == torch.int64
    assert HashGrid(levels=1, log2_table=20, base_res=1024, max_res=1024).mults.dtype == torch.int32
    x = torch.tensor([[0.999, 0.998, 0.997], [0.123, 0.456, 0.789]])
    cell = (x * 1024).floor().long()
    expected = reference_hash(cell, 2**22)
    assert torch.equal(grid.corner_indices(x, 0)[:, 0], expected)


def test_gradcheck_table_and_points() -> None:
    torch.manual_seed(2)
    grid = HashGrid(levels=2, features=2, log2_table=5, base_res=2, max_res=4, init_scale=1.0)
    grid = grid.double()
    assert grid.dense == [True, False]
    # x = (k + u) / 4 with u in [0.15, 0.85] keeps x · 4 and x · 2 away from cell faces.
    x = (torch.randint(0, 4, (5, 3)) + 0.15 + 0.7 * torch.rand(5, 3, dtype=torch.float64)) / 4
    x.requires_grad_(True)
    table = grid.table.detach().clone().requires_grad_(True)

    def encode(table: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
        return functional_call(grid, {"table": table}, (x,))

    assert torch.autograd.gradcheck(encode, (table, x))
    # Double backward, as an eikonal loss on ∂y/∂x needs it.
    assert torch.autograd.gradgradcheck(encode, (table, x))


def test_points_outside_are_clamped() -> None:
    torch.manual_seed(3)
    grid = HashGrid(levels=3, features=2, log2_table=8, base_res=2, max_res=8, init_scale=1.0)
    outside = torch.tensor([[-0.5, 0.3, 1.7], [2.0, -1.0, 0.45]], requires_grad=True)
    boundary = torch.tensor([[0.0, 0.3, 1.0], [1.0, 0.0, 0.45]])
    out = grid(outside)
    torch.testing.assert_close(out, grid(boundary))
    out.sum().backward()
    clamped = torch.tensor([[True, False, True], [True, True, False]])
    assert outside.grad is not None
    assert (outside.grad[clamped] == 0).all() and (outside.grad[~clamped] != 0).all()


@pytest.mark.parametrize("shape", [(5, 2), (3,), (2, 5, 3)])
def test_bad_point_shape_is_rejected(shape: tuple[int, ...]) -> None:
    with pytest.raises(ValueError, match=re.escape(str(list(shape)))):
        HashGrid(levels=1)(torch.rand(shape))


def test_dtype_mismatch_is_rejected() -> None:
    with pytest.raises(ValueError, match="float64"):
        HashGrid(levels=1)(torch.rand(4, 3, dtype=torch.float64))


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"levels": 0}, "levels"),
        ({"features": 0}, "features"),
        ({"log2_table": 0}, "log2_table"),
        ({"log2_table": 31}, "log2_table"),
        ({"base_res": 0}, "base_res"),
        ({"base_res": 16, "max_res": 8}, "max_res"),
        ({"init_scale": -1.0}, "init_scale"),
    ],
)
def test_bad_arguments_are_rejected(kwargs: dict, field: str) -> None:
    with pytest.raises(ValueError, match=field):
        HashGrid(**kwargs)
