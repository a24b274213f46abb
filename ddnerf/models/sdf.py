"""The signed-distance field for RGB-D mapping (``model=sdf``): hash grid + one-blob, two decoders.

Co-SLAM's joint encoding in plain PyTorch: a point is encoded by the multi-resolution hash grid
(detail) and by a one-blob encoding of its coordinates (smooth, so that regions no sample has
reached yet still get a coherent value); a small MLP maps both to the signed distance and a
geometry feature, and a second small MLP maps the feature and the one-blob code to colour. The
hash tables hold most of the parameters, so they set the bytes of every message.

# Shapes: N points, B one-blob bins per axis, L·F hash features, G geometry features
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import torch
from torch import Tensor, nn

from ddnerf.models.config import (
    HashGridSettings,
    ModelConfig,
    PoseSettings,
    check_min,
    check_positive,
)
from ddnerf.models.hashgrid import HashGrid
from ddnerf.models.poses import FRAME_KINDS

POSE_SOLVERS = ("joint", "track")
"""``model.pose_solver``: how a robot's refined poses take their steps (``SDFConfig``)."""


@dataclass
class SDFConfig(ModelConfig, HashGridSettings, PoseSettings):
    """The signed-distance + colour field of RGB-D mapping (``model.kind=sdf``, preset ``sdf``).

    Attributes:
        n_coarse: stratified samples per training ray over [near, D + τ].
        blob_bins: one-blob bins per axis of the smooth position encoding.
        truncation: the truncation distance τ, scene units (metres for RGB-D scenes): the band
            around the measured surface where the SDF loss applies; ŝ is the distance in units
            of τ.
        n_surface: extra samples per training ray within ±τ of the measured depth.
        eval_samples: evenly spaced samples over [near, far] when searching a ray's first zero
            crossing (test-view depth and colour); the crossing is then interpolated linearly.
        bounds: the scene box [x_min, y_min, z_min, x_max, y_max, z_max], scene units; null
            takes it from the data (the points every training depth map sees, padded by 2 τ).
        w_color: weight of the colour loss (Co-SLAM's).
        w_depth: weight of the rendered-depth loss (Co-SLAM's).
        w_sdf: weight of the SDF loss in the truncation band (ŝ in units of τ: Co-SLAM's 1000
            on distances in metres with τ = 0.1).
        w_free: weight of the free-space loss in front of the band (Co-SLAM's).
        mesh_voxel: grid spacing of marching cubes for the final mesh, scene units.
        culling: how the meshes are culled before they are scored, a key of
            ``eval.mesh_metrics.CULLING``: "ddnerf" (points seen by a training camera, within
            its depth) or "nice-slam" (faces in some camera's frustum, no occlusion test), so
            that scores can be set beside NICE-SLAM's and Co-SLAM's tables
            (docs/mapping-evaluation.md).
        pose_prior: weight per metre of the odometry prior on refined poses (``models.poses.
            odometry_prior``: 1/σ² for an odometry off by σ over a metre); 0: none.
        pose_solver: one of ``POSE_SOLVERS``: ``joint``, Adam on the field's own loss's
            gradient at ``pose_lr``, with the field; ``track``, Gauss–Newton steps of the
            keyframes' point-to-plane misfit against the map after each of the field's
            (``tasks.track``; ``refine_poses=frames`` only).
        pose_lr: ``joint``'s Adam step size (radians and scene units), decaying tenfold.
        robot_frame: what ``refine_poses=frames+frame`` learns of each robot's frame, a
            ``models.poses.FRAME_KINDS``: ``se3`` or ``gravity-aligned`` (yaw and translation:
            ground robots whose odometry knows the vertical).
        frame_start: the starting guess of each robot's frame in the team's, one
            [x, y, z, yaw_deg] per robot (robot 0's is the team's frame and stays put); null:
            the identity (the robots' odometry frames roughly agree).
        Pose refinement: ``PoseSettings`` (``refine_poses``).
    """

    KIND: ClassVar[str] = "sdf"
    TASK: ClassVar[str] = "mapping"
    RHO: ClassVar[float] = 1e-2  # the best of 1e-4..1e-1 on the procedural room (2026-12-13)

    width: int = 32
    hash_levels: int = 16
    hash_log2_table: int = 16
    hash_max_res: int = 512
    chunk: int = 4096
    n_coarse: int = 32
    blob_bins: int = 16
    truncation: float = 0.1
    n_surface: int = 11
    eval_samples: int = 256
    bounds: list[float] | None = None
    w_color: float = 5.0
    w_depth: float = 0.1
    w_sdf: float = 10.0
    w_free: float = 10.0
    mesh_voxel: float = 0.03
    culling: str = "ddnerf"
    pose_prior: float = 100.0
    pose_solver: str = "joint"
    pose_lr: float = 3e-3  # the best of 1e-3 and 3e-3 with 3 % drift (apartment 0)
    robot_frame: str = "se3"
    frame_start: list[list[float]] | None = None

    def __post_init__(self) -> None:
        from ddnerf.eval.mesh_metrics import CULLING

        super().__post_init__()
        self.check_grid()
        self.check_poses()
        self.check_robot_frames()
        if self.culling not in CULLING:
            raise ValueError(f"model.culling={self.culling!r} is unknown; valid: {list(CULLING)}")
        for name, low in (("n_coarse", 2), ("blob_bins", 1), ("n_surface", 0)):
            check_min(name, getattr(self, name), low)
        check_min("eval_samples", self.eval_samples, 2)
        for name in ("truncation", "mesh_voxel"):
            check_positive(name, getattr(self, name))
        for name in ("w_color", "w_depth", "w_sdf", "w_free"):
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or not 0.0 <= value < math.inf:
                raise ValueError(f"model.{name} must be a finite number >= 0, got {value!r}")
        if self.bounds is not None:
            b = list(self.bounds)
            ok = len(b) == 6 and all(isinstance(v, (int, float)) and math.isfinite(v) for v in b)
            if not ok or not all(b[i] < b[i + 3] for i in range(3)):
                raise ValueError(
                    "model.bounds must be null or [x_min, y_min, z_min, x_max, y_max, z_max] "
                    f"with finite values and each min < max, got {b!r}"
                )

    def check_robot_frames(self) -> None:
        prior = self.pose_prior
        number = isinstance(prior, (int, float)) and not isinstance(prior, bool)
        if not number or not (math.isfinite(prior) and prior >= 0):
            raise ValueError(f"model.pose_prior must be a finite number >= 0, got {prior!r}")
        if self.pose_solver not in POSE_SOLVERS:
            raise ValueError(
                f"model.pose_solver={self.pose_solver!r} is unknown; valid: {list(POSE_SOLVERS)}"
            )
        check_positive("pose_lr", self.pose_lr)
        if self.pose_solver == "track" and self.refine_poses == "frames+frame":
            raise ValueError(
                "model.pose_solver=track refines each frame's pose only (tracked, the robots' "
                "frames moved further off): use model.refine_poses=frames, or "
                "model.pose_solver=joint to learn the robots' frames"
            )
        if self.robot_frame not in FRAME_KINDS:
            raise ValueError(
                f"model.robot_frame={self.robot_frame!r} is unknown; valid: {list(FRAME_KINDS)}"
            )
        starts = self.frame_start
        if starts is None:
            return
        ok = isinstance(starts, (list, tuple)) and all(
            isinstance(g, (list, tuple))
            and len(g) == 4
            and all(
                isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
                for v in g
            )
            for g in starts
        )
        if not ok or not starts:
            raise ValueError(
                "model.frame_start must be null or one [x, y, z, yaw_deg] of finite numbers per "
                f"robot, got {starts!r}"
            )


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

    def _geometry(self, points: Tensor) -> tuple[Tensor, Tensor]:
        """[ŝ, g] [N, 1 + G] and the one-blob code [N, 3 B] at points [..., 3]."""
        u = self.unit(points.reshape(-1, 3))
        blob = one_blob(u, self.blob_bins)
        return self.sdf_net(torch.cat((self.grid(u), blob), dim=-1)), blob

    def forward(self, points: Tensor) -> tuple[Tensor, Tensor]:
        """ŝ [...] and rgb [..., 3] at points [..., 3]."""
        shape = points.shape[:-1]
        h, blob = self._geometry(points)
        rgb = torch.sigmoid(self.color_net(torch.cat((h[:, 1:], blob), dim=-1)))
        return h[:, 0].reshape(shape), rgb.reshape(*shape, 3)

    def distance(self, points: Tensor) -> Tensor:
        """ŝ [...] alone at points [..., 3] (searching for surfaces: no colour computed)."""
        return self._geometry(points)[0][:, 0].reshape(points.shape[:-1])

    def sdf(self, points: Tensor) -> Tensor:
        """Signed distance [N] in scene units at points [N, 3] (for marching cubes)."""
        return self.truncation * self.distance(points)

    def color(self, points: Tensor) -> Tensor:
        """Colour [N, 3] at points [N, 3] (the mesh's vertex colours)."""
        return self(points)[1]
