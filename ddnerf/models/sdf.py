"""The signed-distance field for RGB-D mapping (``model=sdf``): hash grid + one-blob, two decoders.

Co-SLAM's joint encoding in plain PyTorch: a point is encoded by the multi-resolution hash grid
(detail) and by a one-blob encoding of its coordinates (smooth, so that regions no sample has
reached yet still get a coherent value); a small MLP maps both to the signed distance and a
geometry feature, and a second small MLP maps the feature and the one-blob code to colour. The
hash tables hold most of the parameters, so they set the bytes of every message.

# Shapes: N points, B one-blob bins per axis, L·F hash features, G geometry features
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from ddnerf.models.hashgrid import HashGrid


def one_blob(u: Tensor, bins: int) -> Tensor:
    """One-blob encoding of coordinates u [N, D] in [0, 1]: [N, D·B].

    Each coordinate becomes B Gaussian kernels at the bin centres c_b = (b + ½)/B with width
    σ = 1/B: ``exp(−(u − c_b)² / (2σ²))`` (Müller et al. 2019, as in Co-SLAM).
    """
    centres = (torch.arange(bins, dtype=u.dtype, device=u.device) + 0.5) / bins
    code = torch.exp(-0.5 * ((u[..., None] - centres) * bins).square())
    return code.flatten(-2)


class SDFField(nn.Module):
    """``x -> (ŝ, c)``: signed distance in units of the truncation distance, and colour.

    ``u = (x − lo) / max(hi − lo)`` maps the scene box into the unit cube (one scale for all
    axes, so hash cells are cubes), clamped to [0, 1]³. ``[ŝ, g] = MLP_s([hash(u), blob(u)])``,
    ``c = sigmoid(MLP_c([g, blob(u)]))``; the distance in scene units is ``truncation · ŝ``
    (``sdf``), positive in free space.

    The box is a buffer: checkpointed with the model, identical on every agent, never sent.

    Args:
        grid: the hash-grid encoding.
        bounds: [2, 3] the scene box (min corner, max corner), scene units.
        blob_bins: B, one-blob bins per axis.
        width: hidden units of both decoders.
        geo_features: G, features from the SDF decoder to the colour decoder.
        truncation: the truncation distance, scene units (the SDF losses' band).
    """

    def __init__(
        self,
        grid: HashGrid,
        bounds: Tensor,
        blob_bins: int,
        width: int,
        geo_features: int,
        truncation: float,
    ) -> None:
        super().__init__()
        self.grid = grid
        self.blob_bins = blob_bins
        self.truncation = float(truncation)
        self.register_buffer("bounds", torch.as_tensor(bounds, dtype=torch.float32).clone())
        blob = 3 * blob_bins
        self.sdf_net = nn.Sequential(
            nn.Linear(grid.out_dim + blob, width), nn.ReLU(), nn.Linear(width, 1 + geo_features)
        )
        self.color_net = nn.Sequential(
            nn.Linear(geo_features + blob, width), nn.ReLU(), nn.Linear(width, 3)
        )

    def unit(self, points: Tensor) -> Tensor:
        """Points [N, 3] in the unit cube of the scene box, clamped to [0, 1]³."""
        lo, hi = self.bounds[0], self.bounds[1]
        return ((points - lo) / (hi - lo).max()).clamp(0.0, 1.0)

    def forward(self, points: Tensor) -> tuple[Tensor, Tensor]:
        """ŝ [...] and rgb [..., 3] at points [..., 3]."""
        shape = points.shape[:-1]
        u = self.unit(points.reshape(-1, 3))
        blob = one_blob(u, self.blob_bins)
        h = self.sdf_net(torch.cat((self.grid(u), blob), dim=-1))
        rgb = torch.sigmoid(self.color_net(torch.cat((h[:, 1:], blob), dim=-1)))
        return h[:, 0].reshape(shape), rgb.reshape(*shape, 3)

    def sdf(self, points: Tensor) -> Tensor:
        """Signed distance [N] in scene units at points [N, 3] (for marching cubes)."""
        return self.truncation * self(points)[0]

    def color(self, points: Tensor) -> Tensor:
        """Colour [N, 3] at points [N, 3] (the mesh's vertex colours)."""
        return self(points)[1]
