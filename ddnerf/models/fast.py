"""The fast field (``model.kind=hashgrid``): hash-grid encoding, two small MLPs, occupancy grid.

σ and a geometry feature come from a one-hidden-layer MLP on the multi-resolution hash encoding
of x; the colour from a one-hidden-layer MLP on that feature and γ(d). Most of the parameters
are the hash tables, and most of a step's work is gathering from them rather than matrix
products, which is what makes a step cheap on a CPU. The occupancy grid skips samples in empty
space: the field is only evaluated where its own grid says there is density.

# Shapes: N points, L·F encoding features, G geometry features
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from ddnerf.models.config import HashGridSettings, ModelConfig, RaySettings, check_min
from ddnerf.models.encoding import PositionalEncoding
from ddnerf.models.hashgrid import HashGrid
from ddnerf.models.occupancy import OccupancyGrid

MAX_LOG_DENSITY = 15.0  # σ = exp(h) is clipped at e^15: beyond that a sample is opaque anyway


@dataclass
class FastFieldConfig(ModelConfig, RaySettings, HashGridSettings):
    """The fast field (``model.kind=hashgrid``, preset ``fast``): one pass of ``n_coarse``
    samples per ray, of which the occupancy grid skips those in empty space.

    Attributes:
        dir_freqs: octaves of the view-direction encoding.
        bound: the scene lies in [−bound, bound]³ (world units; Blender scenes fit in 1.5, NDC
            scenes in 1); density is 0 outside.
        occ_resolution: occupancy grid cells per side over the scene box.
        occ_threshold: density at or below which a cell is skipped (0.5: an opacity of 1.5 %
            per sample at 0.03 spacing, lego's 128 samples over [2, 6]).
        occ_decay: factor on the old estimate at each update, in (0, 1]. 0.8 empties a cell
            that stopped holding density within a few updates (0.95, instant-ngp's, took 45
            rounds of lego to start skipping at all, for 4 times the step time until then).
        occ_every: training steps between occupancy updates.
    """

    KIND: ClassVar[str] = "hashgrid"
    TASK: ClassVar[str] = "radiance"
    RHO: ClassVar[float] = 1e-4

    n_coarse: int = 128
    dir_freqs: int = 4
    bound: float = 1.5
    occ_resolution: int = 64
    occ_threshold: float = 0.5
    occ_decay: float = 0.8
    occ_every: int = 16

    def __post_init__(self) -> None:
        super().__post_init__()
        self.check_rays()
        self.check_grid()
        check_min("dir_freqs", self.dir_freqs, 0)
        for name, low in (("occ_resolution", 1), ("occ_every", 1)):
            check_min(name, getattr(self, name), low)
        if not 0.0 < self.bound < math.inf:
            raise ValueError(f"model.bound must be a finite number > 0, got {self.bound!r}")
        if not 0.0 <= self.occ_threshold < math.inf:
            raise ValueError(
                f"model.occ_threshold must be a finite number >= 0, got {self.occ_threshold!r}"
            )
        if not 0.0 < self.occ_decay <= 1.0:
            raise ValueError(f"model.occ_decay must be in (0, 1], got {self.occ_decay!r}")


class FastField(nn.Module):
    """Radiance field ``(x, d) -> (c, σ)`` on a hash grid, with empty-space skipping.

    ``[h, g] = MLP_σ(enc(x))``, ``σ = exp(min(h, 15))``, ``c = sigmoid(MLP_c([g, γ(d)]))``, where
    enc is the hash encoding of x mapped from [−bound, bound]³ to [0, 1]³. σ = 0 (and c = 0)
    outside the box and wherever the occupancy grid says the cell is empty; the MLPs run only
    on the remaining samples.

    Args:
        grid: the hash-grid encoding.
        occupancy: the empty-space grid, over the same box.
        width: hidden units of both MLPs.
        geo_features: G, features passed from the density MLP to the colour MLP.
        dir_freqs: octaves of the direction encoding.
    """

    def __init__(
        self,
        grid: HashGrid,
        occupancy: OccupancyGrid,
        width: int,
        geo_features: int,
        dir_freqs: int,
    ) -> None:
        super().__init__()
        self.grid = grid
        self.occupancy = occupancy
        self.bound = occupancy.bound
        self.density_net = nn.Sequential(
            nn.Linear(grid.out_dim, width), nn.ReLU(), nn.Linear(width, 1 + geo_features)
        )
        self.dir_enc = PositionalEncoding(dir_freqs)
        self.color_net = nn.Sequential(
            nn.Linear(geo_features + self.dir_enc.out_dim(3), width),
            nn.ReLU(),
            nn.Linear(width, 3),
        )

    def features(self, points: Tensor) -> tuple[Tensor, Tensor]:
        """σ [N] and the geometry feature [N, G] at points [N, 3] (no skipping)."""
        h = self.density_net(self.grid((points + self.bound) / (2 * self.bound)))
        return torch.exp(h[:, 0].clamp(max=MAX_LOG_DENSITY)), h[:, 1:]

    def density(self, points: Tensor) -> Tensor:
        """σ [N] at points [N, 3], without skipping (what the occupancy grid measures)."""
        return self.features(points)[0]

    def forward(self, points: Tensor, dirs: Tensor) -> tuple[Tensor, Tensor]:
        """rgb [..., 3] and σ [...] at points [..., 3] seen along dirs [..., 3] (or one per ray,
        [N, 1, 3] for points [N, S, 3])."""
        shape = points.shape[:-1]
        per_ray = dirs.shape[:-1] != shape  # one direction per ray: look it up per kept sample
        points = points.reshape(-1, 3)
        dirs = dirs.reshape(-1, 3)
        keep = self.occupancy.occupied(points).nonzero().squeeze(-1)
        sigma = points.new_zeros(points.shape[0])
        rgb = points.new_zeros(points.shape[0], 3)
        if keep.numel():
            sigma_kept, geo = self.features(points[keep])
            ray = keep // shape[-1] if per_ray else keep
            d_enc = self.dir_enc(F.normalize(dirs[ray], dim=-1))
            rgb_kept = torch.sigmoid(self.color_net(torch.cat((geo, d_enc), dim=-1)))
            sigma = sigma.index_put((keep,), sigma_kept)
            rgb = rgb.index_put((keep,), rgb_kept)
        return rgb.reshape(*shape, 3), sigma.reshape(shape)

    def before_step(self) -> None:
        """Called before every training step: keeps the occupancy grid up to date."""
        self.occupancy.step(self.density)
