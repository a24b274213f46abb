"""The NeRF multilayer perceptron and its coarse/fine container.

# Shapes: ... any leading dimensions (usually N*S flattened samples), W width.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from ddnerf.models.encoding import PositionalEncoding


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
