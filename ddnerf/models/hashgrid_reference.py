"""The hash-grid encoding in plain PyTorch, one level at a time: the reference implementation.

# Shapes: N points, L levels, F features per level, T_l table rows of level l

``models.hashgrid`` explains the encoding and how this implementation was made fast;
``models.hashgrid_kernel``'s fused operator computes the same values and takes its double
backward (eikonal losses) from ``reference_encode`` here.
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import Tensor

_PRIMES = (1, 2654435761, 805459861)
_INT32_LIMIT = 2**31


class GridLayout(NamedTuple):
    """Where each level's table lies in θ [Σ_l T_l, F], and how its rows are indexed."""

    resolutions: list[int]
    """N_l, cells per side of each level."""
    offsets: list[int]
    """First row of each level in θ."""
    sizes: list[int]
    """T_l, rows of each level."""
    dense: list[bool]
    """Whether (N_l + 1)^3 <= T_l (one row per lattice point) rather than hashed."""

    def op_args(self) -> tuple[list[int], list[int], list[int], list[int]]:
        """The operator's integer-list arguments."""
        return self.resolutions, self.offsets, self.sizes, [int(d) for d in self.dense]


def cell_coords(xt: Tensor, res: int) -> tuple[Tensor, Tensor]:
    """Lower cell corner ⌊x N_l⌋ (clamped to N_l − 1 so x = 1 lies in the last cell) and f.

    Args:
        xt: points [3, N] in [0, 1], coordinate-major.
        res: the level's resolution N_l.

    Returns:
        corner [3, N] (floating, integral values) and f = x N_l − corner [3, N], in [0, 1],
        differentiable in `xt`.
    """
    pos = xt * res
    corner = pos.detach().floor().clamp_max_(res - 1)
    return corner, pos - corner


def corner_index(corner: Tensor, mult: Tensor, size: int, dense: bool) -> Tensor:
    """Table rows h_l(c) of the 8 corners c = corner + (c_x, c_y, c_z), c_d ∈ {0, 1}.

    Args:
        corner: lower cell corner [3, N] (integral values, any dtype).
        mult: per-axis multipliers [3] in the index dtype: (1, N_l + 1, (N_l + 1)^2) when dense,
            else the primes mod T_l.
        size: T_l.
        dense: sum the terms (dense lattice) instead of XOR-ing them and reducing mod T_l.

    Returns:
        Rows [8 · N] within [0, T_l), corner-major: the corner (c_z, c_y, c_x) is block
        4 c_z + 2 c_y + c_x of N entries.
    """
    low = corner.to(mult.dtype)
    terms = torch.stack((low, low + 1), 1)  # [3, 2, N]
    terms *= mult[:, None, None]
    if dense:
        tx, ty, tz = terms.unbind(0)
        rows = (tz[:, None, None] + ty[None, :, None]) + tx[None, None, :]
    else:
        terms &= size - 1
        tx, ty, tz = terms.unbind(0)
        rows = (tz[:, None, None] ^ ty[None, :, None]) ^ tx[None, None, :]
    return rows.view(-1)


def trilinear(corners: Tensor, f: Tensor) -> Tensor:
    """Σ_c w_c(f) e_c as three lerps, along x, then y, then z.

    Args:
        corners: e [F, 2, 2, 2, N], indexed [feature, c_z, c_y, c_x, point].
        f: [3, N] fractional position inside the cell (x, y, z).

    Returns:
        [F, N].
    """
    along_x = torch.lerp(corners[:, :, :, 0], corners[:, :, :, 1], f[0])
    along_y = torch.lerp(along_x[:, :, 0], along_x[:, :, 1], f[1])
    return torch.lerp(along_y[:, 0], along_y[:, 1], f[2])


class _Interpolate(torch.autograd.Function):
    """One level: (θ_l^T [F, T_l], rows [8 N], f [3, N]) -> y_l [F, N], with a fused backward."""

    @staticmethod
    def forward(ctx, table_t: Tensor, rows: Tensor, f: Tensor) -> Tensor:
        ctx.save_for_backward(table_t, rows, f)
        corners = table_t.index_select(1, rows).view(table_t.shape[0], 2, 2, 2, -1)
        return trilinear(corners, f)

    @staticmethod
    def backward(ctx, grad: Tensor) -> tuple[Tensor, None, Tensor]:
        """∂/∂θ[h(c)] += w_c g and ∂/∂f_d = Σ_F g · ∂y/∂f_d, from differentiable ops only."""
        table_t, rows, f = ctx.saved_tensors
        grad = grad.contiguous()
        rows = rows.long()  # index_add_ has no fast int32 path on CPU
        weights = torch.stack((1 - f, f), 1)  # [3, 2, N]: (1 − f_d, f_d)
        w_zy = weights[2][:, None] * weights[1][None]  # [2, 2, N]
        w_corner = (w_zy[:, :, None] * weights[0][None, None]).view(8, -1)
        rows_grad = (grad[:, None] * w_corner).view(grad.shape[0], -1)  # [F, 8 N]
        table_grad = torch.zeros_like(table_t).index_add_(1, rows, rows_grad)
        corners = table_t.index_select(1, rows).view(grad.shape[0], 2, 2, 2, -1)
        # s_c = g · e_c; y is multilinear in f, so ∂y/∂f_d interpolates the d-differences.
        s = (corners * grad[:, None, None, None]).sum(0)  # [2, 2, 2, N]
        s_x = torch.lerp(s[:, :, 0], s[:, :, 1], f[0])  # [2, 2, N]
        s_xy = torch.lerp(s_x[:, 0], s_x[:, 1], f[1])  # [2, N]
        d_x = ((s[:, :, 1] - s[:, :, 0]) * w_zy).sum((0, 1))
        d_y = torch.lerp(s_x[0, 1] - s_x[0, 0], s_x[1, 1] - s_x[1, 0], f[2])
        d_z = s_xy[1] - s_xy[0]
        return table_grad, None, torch.stack((d_x, d_y, d_z))


def level_multipliers(resolutions: list[int], sizes: list[int], dense: list[bool]) -> Tensor:
    """Per-level axis multipliers [L, 3]: (1, N_l + 1, (N_l + 1)^2) when dense, else the primes
    mod T_l; int32 when every product (N_max + 1) · T_l fits, else int64."""
    fits_int32 = (max(resolutions) + 1) * max(sizes) < _INT32_LIMIT
    index_dtype = torch.int32 if fits_int32 else torch.int64
    mults = [
        (1, res + 1, (res + 1) ** 2) if is_dense else tuple(p % size for p in _PRIMES)
        for res, size, is_dense in zip(resolutions, sizes, dense)
    ]
    return torch.tensor(mults, dtype=index_dtype)


def reference_encode(
    x: Tensor, table: Tensor, layout: GridLayout, mults: Tensor | None = None
) -> Tensor:
    """The encoding [N, L · F] of points x [N, 3] in [0, 1]^3 from θ [Σ_l T_l, F], in plain
    PyTorch (one `_Interpolate` per level); `mults` from `level_multipliers` (made if None)."""
    sizes, dense = layout.sizes, layout.dense
    if mults is None:
        mults = level_multipliers(layout.resolutions, sizes, dense).to(x.device)
    xt = x.t().contiguous()
    tables = table.t().contiguous().split(sizes, dim=1)
    outs = []
    for level, (res, size) in enumerate(zip(layout.resolutions, sizes)):
        corner, f = cell_coords(xt, res)
        rows = corner_index(corner, mults[level], size, dense[level])
        outs.append(_Interpolate.apply(tables[level], rows, f))
    return torch.stack(outs).permute(2, 0, 1).reshape(x.shape[0], len(sizes) * table.shape[1])
