"""The NeRF multilayer perceptron and its coarse/fine container.

# Shapes: ... any leading dimensions (usually N*S flattened samples), W width.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from ddnerf.models.config import (
    ModelConfig,
    PoseSettings,
    PoseWindow,
    RaySettings,
    check_min,
    is_int,
)
from ddnerf.models.encoding import PositionalEncoding


@dataclass
class NeRFConfig(ModelConfig, RaySettings, PoseSettings, PoseWindow):
    """The NeRF MLP on γ(x) (``model.kind=nerf``: presets ``tiny``, ``small``, ``nerf``).

    Attributes:
        depth: hidden layers of the density trunk (paper NeRF: 8).
        width: hidden units per trunk layer (paper NeRF: 256); the view branch has width // 2.
        skips: trunk layer indices after which γ(x) is concatenated again, each in
            [0, depth - 2]. Paper NeRF: [4], i.e. the sixth layer sees 256 + 63 inputs.
        pos_freqs: octaves E of the positional encoding of points (paper: 10).
        dir_freqs: octaves E of the encoding of view directions (paper: 4).
        use_viewdirs: colour depends on the view direction; if false, rgb comes from the trunk
            alone.
        fine: train a separate fine network for the hierarchical pass (needs n_fine > 0).
        n_fine: extra importance samples per ray for the hierarchical pass; 0 disables that
            pass (n_coarse must then be >= 3: the fine samples are drawn from the weights of
            interior coarse samples).
    """

    REFINE: ClassVar[tuple[str, ...]] = ("none", "frames")  # photos: no robot frames
    KIND: ClassVar[str] = "nerf"
    TASK: ClassVar[str] = "radiance"

    depth: int = 4
    width: int = 128
    skips: list[int] = field(default_factory=list)
    pos_freqs: int = 10
    dir_freqs: int = 4
    use_viewdirs: bool = True
    fine: bool = True
    n_fine: int = 64

    def __post_init__(self) -> None:
        super().__post_init__()
        self.check_rays()
        self.check_poses()
        self.check_window()
        check_min("depth", self.depth, 1)
        check_min("width", self.width, 1)
        for skip in self.skips:
            if not is_int(skip) or not 0 <= skip <= self.depth - 2:
                raise ValueError(
                    f"model.skips entries must lie in [0, depth - 2 = {self.depth - 2}], "
                    f"got skips={list(self.skips)!r}"
                )
        if len(set(self.skips)) != len(self.skips):
            raise ValueError(f"model.skips has duplicates: {list(self.skips)!r}")
        check_min("pos_freqs", self.pos_freqs, 0)
        check_min("dir_freqs", self.dir_freqs, 0)
        check_min("n_fine", self.n_fine, 0)
        if self.n_fine > 0 and self.n_coarse < 3:
            raise ValueError(
                "model.n_coarse must be >= 3 when model.n_fine > 0 (the fine samples are drawn "
                f"from the weights of interior coarse samples), got n_coarse={self.n_coarse!r}"
            )
        if self.fine and self.n_fine == 0:
            raise ValueError(
                "model.n_fine must be > 0 when model.fine=True (or set model.fine=False), got 0"
            )


class NeRFField(nn.Module):
    """Radiance field F_Θ: (x, d) -> (c, σ), the MLP of the NeRF paper (its figure 7).

    γ(x) goes through `depth` ReLU layers of `width` units, with γ(x) concatenated to the
    output of every layer listed in `skips`. σ = relu(linear(h)) is read from the trunk.
    With view directions, a linear feature layer (no activation) is concatenated with γ(d)
    and passed through one ReLU layer of width // 2 units to give c = sigmoid(linear(·));
    without, c = sigmoid(linear(h)) comes straight from the trunk.

    Args:
        depth: number of trunk layers (>= 1).
        width: units per trunk layer.
        skips: trunk layer indices in [0, depth - 2] after which γ(x) is concatenated again.
        pos_freqs: octaves of the point encoding.
        dir_freqs: octaves of the direction encoding (unused without view directions).
        use_viewdirs: make colour depend on the view direction.
    """

    def __init__(
        self,
        depth: int,
        width: int,
        skips: list[int] | tuple[int, ...],
        pos_freqs: int,
        dir_freqs: int,
        use_viewdirs: bool,
    ) -> None:
        super().__init__()
        self.skips = tuple(int(s) for s in skips)
        if any(not 0 <= s <= depth - 2 for s in self.skips):
            raise ValueError(f"skips must lie in [0, depth - 2 = {depth - 2}], got {self.skips!r}")
        self.use_viewdirs = use_viewdirs
        self.pos_enc = PositionalEncoding(pos_freqs)
        pos_dim = self.pos_enc.out_dim(3)
        in_dims = [pos_dim] + [
            width + (pos_dim if i - 1 in self.skips else 0) for i in range(1, depth)
        ]
        self.trunk = nn.ModuleList(nn.Linear(d, width) for d in in_dims)
        self.sigma_head = nn.Linear(width, 1)
        if use_viewdirs:
            self.dir_enc = PositionalEncoding(dir_freqs)
            half = max(width // 2, 1)
            self.feature = nn.Linear(width, width)
            self.view_layer = nn.Linear(width + self.dir_enc.out_dim(3), half)
            self.rgb_head = nn.Linear(half, 3)
        else:
            self.rgb_head = nn.Linear(width, 3)

    def forward(self, points: Tensor, dirs: Tensor) -> tuple[Tensor, Tensor]:
        """Evaluate the field.

        Args:
            points: sample positions x, [..., 3].
            dirs: view directions d, [..., 3] or broadcastable to points (one per ray,
                [N, 1, 3] for points [N, S, 3]), any non-zero length (normalised here).

        Returns:
            rgb in (0, 1), [..., 3], and density σ >= 0, [...].
        """
        x_enc = self.pos_enc(points)
        h = x_enc
        for i, layer in enumerate(self.trunk):
            h = F.relu(layer(h))
            if i in self.skips:
                h = torch.cat((x_enc, h), dim=-1)
        sigma = F.relu(self.sigma_head(h)).squeeze(-1)
        if self.use_viewdirs:
            # view_layer([f, γ(d)]) = W_f f + W_d γ(d) + b, with W_d γ(d) once per direction
            d_enc = self.dir_enc(F.normalize(dirs, dim=-1))
            w_f, w_d = self.view_layer.weight.split((h.shape[-1], d_enc.shape[-1]), dim=1)
            h = F.linear(self.feature(h), w_f, self.view_layer.bias) + F.linear(d_enc, w_d)
            h = F.relu(h)
        rgb = torch.sigmoid(self.rgb_head(h))
        return rgb, sigma


class NeRF(nn.Module):
    """A coarse field and an optional fine field for hierarchical sampling.

    Rendering goes through `ddnerf.rendering.render_rays`; the container only holds the
    parameters so that they are saved, exchanged and optimised together.

    Args:
        coarse: field queried at the stratified samples.
        fine: field queried at the merged stratified + importance samples; None means the
            coarse field is queried again for that pass.
    """

    def __init__(self, coarse: nn.Module, fine: nn.Module | None = None) -> None:
        super().__init__()
        self.coarse = coarse
        self.fine = fine

    @property
    def fine_or_coarse(self) -> nn.Module:
        """The field used for the hierarchical pass."""
        return self.fine if self.fine is not None else self.coarse
