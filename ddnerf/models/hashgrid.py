"""Multi-resolution hash-grid encoding (Müller et al. 2022, "Instant neural graphics primitives").

# Shapes: N points, L levels, F features per level, T_l table rows of level l

Level l has the resolution N_l = ⌊N_min · b^l⌋ with b = exp((ln N_max − ln N_min) / (L − 1)), and
a table θ_l of T_l = min(2^k, (N_l + 1)^3) feature vectors. A point x ∈ [0, 1]^3 falls in the cell
with lower corner ⌊x N_l⌋; its encoding at level l is the trilinear interpolation

    y_l(x) = Σ_c w_c(f) θ_l[h_l(c)],   w_c(f) = Π_d (f_d if c_d = 1 else 1 − f_d),
    f = x N_l − ⌊x N_l⌋

over the 8 corners c of that cell, with the corner index
h_l(c) = c_x + (N_l + 1)(c_y + (N_l + 1) c_z) where the (N_l + 1)^3 lattice fits the table
(no collisions), and otherwise the spatial hash
h_l(c) = (c_x · 1 ⊕ c_y · 2654435761 ⊕ c_z · 805459861) mod T_l. The output is
[y_0(x), ..., y_{L−1}(x)], level-major.

Implementation notes (what made it fast on CPU, all in plain PyTorch):
    * Work is laid out with the points innermost, [F, 2, 2, 2, N], so every elementwise op runs
      over a contiguous run of N values; broadcasts over runs of 2 (corners or F innermost, the
      first rows of the table below) were several times slower per op. The table is gathered
      from its transpose [F, Σ_l T_l] with `index_select`.
    * One Python loop over levels keeps per-level tensors at a few MB. Vectorised over levels,
      the int64 corner tensors reach 32 MB, which glibc serves from fresh mmaps (page faults on
      every call: an int64 add of 4M values took 16 ms, 5 ms with MALLOC_MMAP_THRESHOLD_ raised),
      and the whole encoding was ~2x slower.
    * The hash is exact in int32: (c · P) mod 2^k = (c · (P mod 2^k)) mod 2^k, and the mask
      distributes over ⊕, so each term is masked before the products can overflow. int64 is used
      instead when (N_max + 1) · T_l could exceed 2^31.
    * A custom autograd Function per level: backward scatters w_c · g into the table with
      `index_add_` (int64 index; its int32 path is ~20x slower) and gives ∂/∂f analytically.
      Its backward is built from differentiable ops, so double backward (eikonal losses) works.

The encoding has two implementations with the same values and gradients (`HashGrid(kernel=)`):
"reference", `reference_encode` (``models.hashgrid_reference``), and "fused", the C++ operator of
`ddnerf.models.hashgrid_kernel`, the default on the CPU (several times faster, see
benchmarks/results/hashgrid_kernel.md). The notes and timings below are the reference's.

Measured 2026-12-13 by a one-off script timing each variant (not kept in the repository) on a
2-core Xeon, torch 2.13.0+cpu, float32, N = 65536 points, L = 8, F = 2,
k = 14, N_min = 16, N_max = 256; forward / forward+backward in ms, best of 8 interleaved rounds
(the machine was shared with other jobs, so expect ±10%):

    layout and gather                                      1 thread     2 threads
    [N, L, 8], `table[idx]`                               217 / 388     109 / 279
    [N, L, 8], `F.embedding`                              191 / 573      96 / 456
    [N, L, 8], Function, backward `index_add_`            185 / 389     104 / 223
    per level [8, N, F], `table[idx]`                      63 / 159      33 / 148
    per level [8, N, F], `F.embedding`                     40 / 305      22 / 271
    per level [8, N, F], `index_select`                    40 / 119      24 / 114
    per level [8, N, F], Function, backward `index_add_`   40 / 122      22 / 119
    per level [F, 8, N], autograd through the lerps        34 / 95       24 / 59
    all levels at once [F, 8, L N], fused Function         72 / 166      55 / 104
    per level [F, 8, N], fused Function, int64 rows        34 / 89       25 / 63
    per level [F, 8, N], fused Function, int32 rows (this) 21 / 67       17 / 51
"""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn

from ddnerf.models.hashgrid_kernel import fused_available, fused_encode
from ddnerf.models.hashgrid_reference import (
    GridLayout,
    cell_coords,
    corner_index,
    level_multipliers,
    reference_encode,
)


def level_resolutions(levels: int, base_res: int, max_res: int) -> list[int]:
    """N_l = ⌊N_min · b^l⌋, b = exp((ln N_max − ln N_min) / (L − 1)); [N_min] for L = 1.

    A relative 1e-9 is added before the floor so that values that are integers in exact
    arithmetic (such as N_{L−1} = N_max) are not rounded down by floating-point error.
    """
    if levels == 1:
        return [base_res]
    growth = math.exp((math.log(max_res) - math.log(base_res)) / (levels - 1))
    return [math.floor(base_res * growth**level * (1 + 1e-9)) for level in range(levels)]


def level_table_sizes(resolutions: list[int], log2_table: int) -> list[int]:
    """T_l = min(2^k, (N_l + 1)^3): dense where the lattice fits, else a 2^k-row hash table."""
    return [min(2**log2_table, (res + 1) ** 3) for res in resolutions]


def grid_bytes(levels: int, features: int, log2_table: int, base_res: int, max_res: int) -> int:
    """float32 bytes of all tables, 4 · F · Σ_l T_l, without building the module."""
    resolutions = level_resolutions(levels, base_res, max_res)
    return 4 * features * sum(level_table_sizes(resolutions, log2_table))


KERNELS = ("fused", "reference")
"""The implementations of the encoding: `HashGrid(kernel=...)`, ``model.kernel``."""


def resolve_kernel(kernel: str) -> str:
    """The kernel a HashGrid runs: `kernel`, or "reference" when "fused" cannot be built."""
    if kernel not in KERNELS:
        raise ValueError(f"kernel must be one of {list(KERNELS)}, got {kernel!r}")
    if kernel == "fused" and not fused_available():
        return "reference"
    return kernel


def fused_applies(x: Tensor, table: Tensor) -> bool:
    """The fused operator covers float32/float64 tensors on the CPU."""
    return (
        x.device.type == "cpu"
        and table.device.type == "cpu"
        and table.dtype in (torch.float32, torch.float64)
    )


class HashGrid(nn.Module):
    """Multi-resolution hash-grid encoding x [N, 3] -> [y_0(x), ..., y_{L−1}(x)] [N, L · F].

    All levels' tables live in one parameter `table` [Σ_l T_l, F] (level l in rows
    offsets[l] : offsets[l] + T_l), so the encoding flattens to one vector of Σ_l T_l · F values.

    Args:
        levels: number of levels L (>= 1).
        features: feature width F per level (>= 1).
        log2_table: k, the base-2 logarithm of the largest table size (1 to 30).
        base_res: coarsest resolution N_min (>= 1).
        max_res: finest resolution N_max (>= base_res).
        init_scale: table entries start uniform in (−init_scale, init_scale) (>= 0).
        kernel: "fused" (default) runs the C++ operator of `ddnerf.models.hashgrid_kernel` for
            float32/float64 CPU tensors, and the reference elsewhere; when the operator cannot
            be built it falls back to the reference with one warning. "reference" always runs
            the plain-PyTorch encoding. Both give the same values and gradients. The kernel in
            use is `self.kernel`.

    Note:
        Not differentiable at cell faces (f_d ∈ {0, 1}), like any trilinear interpolation, and
        ∂y/∂x = 0 outside [0, 1]^3, where x is clamped.
    """

    def __init__(
        self,
        levels: int = 8,
        features: int = 2,
        log2_table: int = 14,
        base_res: int = 16,
        max_res: int = 256,
        init_scale: float = 1e-4,
        kernel: str = "fused",
    ) -> None:
        super().__init__()
        _check_args(levels, features, log2_table, base_res, max_res, init_scale)
        self.levels, self.features, self.log2_table = levels, features, log2_table
        self.init_scale = init_scale
        self.out_dim = levels * features
        self.resolutions = level_resolutions(levels, base_res, max_res)
        self.table_sizes = level_table_sizes(self.resolutions, log2_table)
        self.offsets = [sum(self.table_sizes[:level]) for level in range(levels)]
        self.dense = [
            (res + 1) ** 3 <= size for res, size in zip(self.resolutions, self.table_sizes)
        ]
        self.layout = GridLayout(self.resolutions, self.offsets, self.table_sizes, self.dense)
        mults = level_multipliers(self.resolutions, self.table_sizes, self.dense)
        # Not persistent: constants of the architecture, not state to save or exchange.
        self.register_buffer("mults", mults, persistent=False)
        self.table = nn.Parameter(torch.empty(sum(self.table_sizes), features))
        self.reset_parameters()
        self.kernel = resolve_kernel(kernel)
        self.window: Tensor | None = None
        """Weights [L] of the levels (BARF's coarse-to-fine window while poses are refined,
        ``models.poses.coarse_to_fine_weights``); None: every level at weight 1."""

    def reset_parameters(self) -> None:
        """θ ~ U(−init_scale, init_scale), from torch's global generator like nn.Linear."""
        nn.init.uniform_(self.table, -self.init_scale, self.init_scale)

    def extra_repr(self) -> str:
        return (
            f"levels={self.levels}, features={self.features}, log2_table={self.log2_table}, "
            f"resolutions={self.resolutions}, params={self.table.numel()}, kernel={self.kernel}"
        )

    def corner_indices(self, x: Tensor, level: int) -> Tensor:
        """Rows h_l(c) within level `level`'s table [N, 8], corner 4 c_z + 2 c_y + c_x."""
        xt = self._points(x).t().contiguous()
        corner, _ = cell_coords(xt, self.resolutions[level])
        rows = corner_index(corner, self.mults[level], self.table_sizes[level], self.dense[level])
        return rows.view(8, -1).t().long()

    def forward(self, x: Tensor) -> Tensor:
        """Encode points x [N, 3] (clamped to [0, 1]^3) into [N, L · F], level-major."""
        x = self._points(x)
        if self.kernel == "fused" and fused_applies(x, self.table):
            out = fused_encode(x, self.table, self.layout)
        else:
            out = reference_encode(x, self.table, self.layout, mults=self.mults)
        if self.window is None:
            return out
        w = self.window.to(out)
        return (out.view(len(out), self.levels, self.features) * w[:, None]).view_as(out)

    def _points(self, x: Tensor) -> Tensor:
        if x.ndim != 2 or x.shape[1] != 3:
            raise ValueError(f"HashGrid expects points of shape [N, 3], got {list(x.shape)}")
        if x.dtype != self.table.dtype:
            raise ValueError(f"points are {x.dtype} but the tables are {self.table.dtype}")
        return x.clamp(0.0, 1.0)


def _check_args(
    levels: int, features: int, log2_table: int, base_res: int, max_res: int, init_scale: float
) -> None:
    for name, value, low in (("levels", levels, 1), ("features", features, 1)):
        if value < low:
            raise ValueError(f"{name} must be >= {low}, got {value!r}")
    if not 1 <= log2_table <= 30:
        raise ValueError(f"log2_table must be in [1, 30], got {log2_table!r}")
    if base_res < 1:
        raise ValueError(f"base_res must be >= 1, got {base_res!r}")
    if max_res < base_res:
        raise ValueError(f"max_res must be >= base_res ({base_res}), got {max_res!r}")
    if init_scale < 0:
        raise ValueError(f"init_scale must be >= 0, got {init_scale!r}")
