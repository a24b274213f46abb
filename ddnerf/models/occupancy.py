"""An occupancy grid for empty-space skipping: which cells of the scene box hold any density.

The grid covers the box [−1, 1]³ (the field's scene box in its own coordinates,
``FastField.unit``) with R³ cells and keeps, per cell, a running estimate of the field's
density there: every ``every`` training steps each cell's density is measured at one random
point inside it, and the estimate becomes ``max(decay · old, new)`` (the first update takes
``new`` as it is). A sample is skipped (density 0, the field not evaluated) when its cell's
estimate is at most ``min(threshold, mean estimate)``, or when it lies outside the box: the
mean keeps the densest cells occupied even when the whole field is faint (early in training, or
a field pulled towards its neighbours'), so the grid never empties itself for good. Until the
first update every cell in the box counts as occupied.

Because the estimate is a max and a new measurement enters it undecayed, a cell whose measured
density exceeds the threshold is never skipped until later measurements stay below it long
enough for the decay to bring the estimate down. Each agent keeps the grid of its own field;
the grid is a buffer, not a parameter: it is never sent.

# Shapes: N points, R cells per side
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import Tensor, nn


class OccupancyGrid(nn.Module):
    """R³ cells over [−1, 1]³ with a running density estimate per cell.

    Args:
        resolution: R, cells per side.
        threshold: density at or below which a cell counts as empty.
        decay: factor applied to the old estimate at each update, in (0, 1].
        every: training steps between updates.
        chunk: points per density evaluation during an update (bounds memory).
    """

    def __init__(
        self,
        resolution: int,
        threshold: float,
        decay: float = 0.95,
        every: int = 16,
        chunk: int = 65536,
    ) -> None:
        super().__init__()
        self.resolution = resolution
        self.threshold = threshold
        self.decay = decay
        self.every = every
        self.chunk = chunk
        self.register_buffer("density", torch.full((resolution**3,), float("inf")))
        self.register_buffer("steps", torch.zeros((), dtype=torch.int64))
        self.register_buffer("updates", torch.zeros((), dtype=torch.int64))
        # min(threshold, mean estimate), set by each update; −1 (every cell occupied) before
        self.register_buffer("cutoff", torch.tensor(-1.0))

    def inside(self, points: Tensor) -> Tensor:
        """Whether each point [N, 3] lies in the box (strictly inside), [N] bool."""
        return (points.abs() < 1.0).all(dim=-1)

    def cell_index(self, points: Tensor) -> Tensor:
        """Flat index ``x + R (y + R z)`` of the cell of each point [N, 3], clamped into the box."""
        r = self.resolution
        ijk = (0.5 * (points + 1.0) * r).floor().long().clamp(0, r - 1)
        return ijk[:, 0] + r * (ijk[:, 1] + r * ijk[:, 2])

    def occupied(self, points: Tensor) -> Tensor:
        """Whether the field must be evaluated at each point [N, 3]: inside the box and in a cell
        whose estimate exceeds ``cutoff``, [N] bool."""
        keep = self.inside(points)
        return keep & (self.density[self.cell_index(points)] > self.cutoff)

    def fraction(self) -> float:
        """The share of cells that are occupied."""
        return float((self.density > self.cutoff).float().mean())

    def cell_centers(self) -> Tensor:
        """Centre of every cell, [R³, 3], in flat-index order."""
        r = self.resolution
        i = torch.arange(r, dtype=torch.float32, device=self.density.device)
        z, y, x = torch.meshgrid(i, i, i, indexing="ij")
        ijk = torch.stack((x, y, z), dim=-1).reshape(-1, 3)
        return (ijk + 0.5) / r * 2.0 - 1.0

    @torch.no_grad()
    def update(self, density_fn: Callable[[Tensor], Tensor], jitter: bool = True) -> None:
        """Measures ``density_fn`` (points [M, 3] -> σ [M]) at one point per cell (its centre
        plus a uniform offset within the cell when ``jitter``, drawn from torch's global
        generator) and folds it into the estimate."""
        points = self.cell_centers()
        if jitter:
            cell = 2.0 / self.resolution
            # drawn on the CPU, so an agent on a GPU draws the same offsets
            points = points + (torch.rand(points.shape) - 0.5).to(points.device) * cell
        new = torch.cat([density_fn(p) for p in points.split(self.chunk)]).float()
        if int(self.updates) == 0:
            self.density.copy_(new)
        else:
            torch.maximum(self.density * self.decay, new, out=self.density)
        self.updates += 1
        self.cutoff.fill_(min(self.threshold, float(self.density.mean())))

    def step(self, density_fn: Callable[[Tensor], Tensor]) -> bool:
        """Counts one training step; updates every ``every`` steps (also the first). Returns
        whether it updated."""
        due = int(self.steps) % self.every == 0
        self.steps += 1
        if due:
            self.update(density_fn)
        return due
