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

from ddnerf.models.config import (
    HashGridSettings,
    ModelConfig,
    PoseSettings,
    PoseWindow,
    RaySettings,
    check_min,
)
from ddnerf.models.encoding import PositionalEncoding
from ddnerf.models.hashgrid import HashGrid
from ddnerf.models.occupancy import OccupancyGrid

MAX_LOG_DENSITY = 15.0  # σ = exp(h) is clipped at e^15: beyond that a sample is opaque anyway


@dataclass
class FastFieldConfig(ModelConfig, RaySettings, HashGridSettings, PoseSettings, PoseWindow):
    """The fast field (``model.kind=hashgrid``, preset ``fast``): one pass of ``n_coarse``
    samples per ray, of which the occupancy grid skips those in empty space.

    Attributes:
        dir_freqs: octaves of the view-direction encoding.
        bound: null (the default): the scene box comes from the training cameras
            (``data.scene_box``: a half-side of 1.50 around the origin on lego, 1.43 on fern
            in NDC); a number: the box is [−bound, bound]³ around the origin, scene units.
            Density is 0 outside the box.
        contract: whether space beyond the box is contracted into a shell around it (a
            real capture's background): u ↦ (2 − 1/‖u‖∞) u/‖u‖∞ beyond ‖u‖∞ = 1 in the box's
            coordinates, as mip-NeRF 360 does with the L∞ norm, and samples spaced to match
            (``sampling.contracted_samples``). null (the default): when the cameras' far
            plane reaches beyond 3 half-sides of the box (``data.scene_box.reaches_beyond``);
            never in NDC.
        occ_resolution: occupancy grid cells per side over the scene box.
        occ_threshold: density at or below which a cell is skipped, in units of the box:
            σ times the box's half-side (0.75: σ = 0.5 on lego's box of half-side 1.5, an
            opacity of 1.5 % per sample at 0.03 spacing, lego's 128 samples over [2, 6]). In
            units of the box, a scene measured in other units is skipped the same way. Beyond
            a contracted box, σ times the depth one sample there stands for (`box_density`).
        occ_decay: factor on the old estimate at each update, in (0, 1]. 0.8 empties a cell
            that stopped holding density within a few updates (0.95, instant-ngp's, took 45
            rounds of lego to start skipping at all, for 4 times the step time until then).
        occ_every: training steps between occupancy updates.
        n_coarse_ndc: samples per ray on NDC rays (forward-facing scenes, ``dataset.ndc``) in
            place of ``n_coarse``. An NDC ray runs from the near plane to infinity and its
            uniform samples are uniform in disparity, and there the occupancy grid skips few of
            them, so each one costs: on fern 2 agents with 32 end 0.1 dB below 64 in half the
            time (``benchmarks/results/fast_field_fern.md``); 128 buys 0.7 dB for 1.6× of 64's.
        stop_below: transmittance below which a ray's remaining samples are dropped before
            the field is evaluated for colour and gradients (early stopping,
            ``rendering.marching``: a gradient-free density pass first); 0 keeps every occupied
            sample. Each dropped sample changes a pixel by less than this.
        coarse_to_fine: ``PoseWindow``'s, but off (null) by default here: a hash grid with its
            levels held back is a coarse field for half the run, and the poses refined under
            it diverged (the procedural scene, 3° and 5 % off: 3° → 10.6–13.2°, 7.3 dB, below
            the 14.0 dB of the poses left as given) or grew worse (lego 100×100: 3° → 4.1°,
            18.4 dB); with every level from the start they improved on both (3° → 1.7–2.1°,
            22.1 dB; lego 1.7–1.9°, 22.1 dB). Single runs of the development set
            (docs/poses.md), not yet confirmed on the validation set.
    """

    REFINE: ClassVar[tuple[str, ...]] = ("none", "frames")  # photos: no robot frames
    KIND: ClassVar[str] = "hashgrid"
    TASK: ClassVar[str] = "radiance"
    # C-ADMM's ρ against the prox step's metric (√v̂ + ε)/lr, small on the tables' rare entries:
    # 1e-4 held back the first rounds (single runs, fern, 60 rounds: 18.7 dB vs 20.4 at 1e-5;
    # 1e-3 stalls); 300 rounds on both sets: benchmarks/results/validation.md
    RHO: ClassVar[float] = 1e-5

    n_coarse: int = 128
    n_coarse_ndc: int = 32
    dir_freqs: int = 4
    bound: float | None = None
    contract: bool | None = None
    occ_resolution: int = 64
    occ_threshold: float = 0.75
    occ_decay: float = 0.8
    occ_every: int = 16
    stop_below: float = 0.0
    coarse_to_fine: list[float] | None = None

    def __post_init__(self) -> None:
        super().__post_init__()
        self.check_rays()
        self.check_grid()
        self.check_poses()
        self.check_window()
        check_min("dir_freqs", self.dir_freqs, 0)
        for name, low in (("n_coarse_ndc", 1), ("occ_resolution", 1), ("occ_every", 1)):
            check_min(name, getattr(self, name), low)
        if self.bound is not None and not 0.0 < self.bound < math.inf:
            raise ValueError(
                f"model.bound must be null (from the cameras) or a finite number > 0, "
                f"got {self.bound!r}"
            )
        if not 0.0 <= self.occ_threshold < math.inf:
            raise ValueError(
                f"model.occ_threshold must be a finite number >= 0, got {self.occ_threshold!r}"
            )
        if not 0.0 <= self.stop_below < 1.0:
            raise ValueError(f"model.stop_below must be in [0, 1), got {self.stop_below!r}")
        if not 0.0 < self.occ_decay <= 1.0:
            raise ValueError(f"model.occ_decay must be in (0, 1], got {self.occ_decay!r}")


def contract(u: Tensor) -> Tensor:
    """½ u inside the unit cube, ½ (2 − 1/n) u/n beyond it (n = ‖u‖∞ > 1), for u [N, 3]:
    all of space into [−1, 1]³, the cube into its middle half, continuously."""
    n = u.abs().amax(dim=-1, keepdim=True)
    outer = (2.0 - 1.0 / n.clamp(min=1.0)) * u / n.clamp(min=1.0)
    return 0.5 * torch.where(n <= 1.0, u, outer)


def uncontract(v: Tensor) -> Tensor:
    """The inverse of `contract` on (−1, 1)³: w = 2 v, then w / (n (2 − n)) beyond n = ‖w‖∞ > 1."""
    w = 2.0 * v
    n = w.abs().amax(dim=-1, keepdim=True).clamp(max=2.0 - 1e-6)
    return torch.where(n <= 1.0, w, w / (n.clamp(min=1.0) * (2.0 - n)))


def contraction_stretch(v: Tensor) -> Tensor:
    """How much more depth along a ray one step in contracted coordinates v [N, 3] covers than
    the same step inside the box, [N]: 1 in the box, r² beyond it (r = ‖u‖∞ = 1 / (2 − n),
    n = ‖2v‖∞, so dr/dn = r²), which is what `sampling.contracted_samples`' spacing grows by."""
    n = (2.0 * v).abs().amax(dim=-1).clamp(max=2.0 - 1e-6)
    return torch.where(n <= 1.0, torch.ones_like(n), (2.0 - n).reciprocal().square())


class FastField(nn.Module):
    """Radiance field ``(x, d) -> (c, σ)`` on a hash grid, with empty-space skipping.

    ``[h, g] = MLP_σ(enc(u))``, ``σ = exp(min(h, 15)) / s``, ``c = sigmoid(MLP_c([g, γ(d)]))``,
    with s the box's half-side (the network gives density per half-side, so the same weights
    give the same opacities whatever the scene's units), where
    u = (x − centre) / half-side is x in the scene box's own coordinates, [−1, 1]³, and enc is
    the hash encoding of (u + 1) / 2. σ = 0 (and c = 0) outside the box and wherever the
    occupancy grid (over the box, in u) says the cell is empty; the MLPs run only on the
    remaining samples. With ``contract``, u is `contract` of those coordinates: the box fills
    [−½, ½]³ and everything beyond it the shell out to [−1, 1]³, so no point is outside.

    Args:
        grid: the hash-grid encoding.
        occupancy: the empty-space grid, over [−1, 1]³ in u.
        bounds: [2, 3] the scene box, a cube (min corner, max corner), scene units; a buffer,
            so a checkpoint restores it.
        contract: contract space beyond the box (a buffer too).
        width: hidden units of both MLPs.
        geo_features: G, features passed from the density MLP to the colour MLP.
        dir_freqs: octaves of the direction encoding.
        march: render with `ddnerf.rendering.marching` (only the occupied samples are
            composited; the same result as the dense renderer, cheaper) where it applies.
        stop_below: the marching renderer's early-stopping transmittance (0: off).
    """

    def __init__(
        self,
        grid: HashGrid,
        occupancy: OccupancyGrid,
        bounds: Tensor,
        width: int,
        geo_features: int,
        dir_freqs: int,
        march: bool = True,
        contract: bool = False,
        stop_below: float = 0.0,
    ) -> None:
        super().__init__()
        self.grid = grid
        self.occupancy = occupancy
        self.register_buffer("bounds", torch.as_tensor(bounds, dtype=torch.float32).clone())
        self.register_buffer("contracted", torch.tensor(bool(contract)))
        self.contract = bool(contract)
        self.march = march
        self.stop_below = stop_below
        self.density_net = nn.Sequential(
            nn.Linear(grid.out_dim, width), nn.ReLU(), nn.Linear(width, 1 + geo_features)
        )
        self.dir_enc = PositionalEncoding(dir_freqs)
        self.color_net = nn.Sequential(
            nn.Linear(geo_features + self.dir_enc.out_dim(3), width),
            nn.ReLU(),
            nn.Linear(width, 3),
        )

    @property
    def center(self) -> Tensor:
        """The box's centre [3], scene units."""
        return self.bounds.mean(dim=0)

    @property
    def half(self) -> Tensor:
        """The box's half-side (a 0-d tensor), scene units."""
        return 0.5 * (self.bounds[1] - self.bounds[0]).max()

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs) -> None:  # noqa: ANN001
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)
        self.contract = bool(self.contracted)  # a checkpoint's setting, not the builder's

    def unit(self, points: Tensor) -> Tensor:
        """points [N, 3] in the box's coordinates u = (x − centre) / half-side, contracted
        when the field contracts."""
        u = (points - self.center) / self.half
        return contract(u) if self.contract else u

    def occupied(self, points: Tensor) -> Tensor:
        """Whether the field must be evaluated at each point [N, 3], [N] bool."""
        return self.occupancy.occupied(self.unit(points))

    def features(self, points: Tensor) -> tuple[Tensor, Tensor]:
        """σ [N] and the geometry feature [N, G] at points [N, 3] (no skipping)."""
        h = self.density_net(self.grid(0.5 * (self.unit(points) + 1.0)))
        return torch.exp(h[:, 0].clamp(max=MAX_LOG_DENSITY)) / self.half, h[:, 1:]

    def density(self, points: Tensor) -> Tensor:
        """σ [N] at points [N, 3], without skipping."""
        return self.features(points)[0]

    def box_density(self, u: Tensor) -> Tensor:
        """σ times the half-side at box coordinates u [N, 3]: what the occupancy grid measures,
        so that its threshold does not depend on the scene's units. Beyond a contracted box, σ
        times the stretch of the contraction too (`contraction_stretch`): a sample there stands
        for that much more depth, so a faint σ is as opaque as a dense one inside."""
        if not self.contract:
            return self.density(self.center + self.half * u) * self.half
        stretch = contraction_stretch(u)
        return self.density(self.center + self.half * uncontract(u)) * self.half * stretch

    def packed(self, points: Tensor, ray: Tensor | None, dirs: Tensor) -> tuple[Tensor, Tensor]:
        """rgb [M, 3] and σ [M] at points [M, 3], all evaluated (the caller has dropped the
        skipped samples). Seen along ``dirs[ray]`` for one direction per ray (dirs [N, 3],
        ray [M] in [0, N); each ray's direction is encoded once), or along dirs [M, 3] when
        `ray` is None."""
        sigma, geo = self.features(points)
        d_enc = self.dir_enc(F.normalize(dirs, dim=-1))
        if ray is not None:
            d_enc = d_enc[ray]
        rgb = torch.sigmoid(self.color_net(torch.cat((geo, d_enc), dim=-1)))
        return rgb, sigma

    def forward(self, points: Tensor, dirs: Tensor) -> tuple[Tensor, Tensor]:
        """rgb [..., 3] and σ [...] at points [..., 3] seen along dirs [..., 3] (or one per ray,
        [N, 1, 3] for points [N, S, 3])."""
        shape = points.shape[:-1]
        per_ray = dirs.shape[:-1] != shape  # one direction per ray: look it up per kept sample
        points = points.reshape(-1, 3)
        dirs = dirs.reshape(-1, 3)
        keep = self.occupied(points).nonzero().squeeze(-1)
        sigma = points.new_zeros(points.shape[0])
        rgb = points.new_zeros(points.shape[0], 3)
        if keep.numel():
            if per_ray:
                rgb_kept, sigma_kept = self.packed(points[keep], keep // shape[-1], dirs)
            else:  # one direction per sample: encode only the kept ones
                rgb_kept, sigma_kept = self.packed(points[keep], None, dirs[keep])
            sigma = sigma.index_put((keep,), sigma_kept)
            rgb = rgb.index_put((keep,), rgb_kept)
        return rgb.reshape(*shape, 3), sigma.reshape(shape)

    def before_step(self) -> None:
        """Called before every training step: keeps the occupancy grid up to date."""
        self.occupancy.step(self.box_density)
