"""Configuration schema of the radiance field and of its ray sampling."""

from __future__ import annotations

import math
from dataclasses import dataclass, field


@dataclass
class ModelConfig:
    """Network sizes and sampling budget of a NeRF.

    `conf/model/*.yaml` select presets of this schema; every field can be overridden from
    the command line (e.g. `model.width=64`).
    """

    name: str = "small"
    """Preset label (e.g. "tiny", "small", "nerf", "fast"); recorded in results, not interpreted."""

    kind: str = "nerf"
    """The field (``models.FIELDS``): ``nerf``, the MLP on γ(x) of the NeRF paper;
    ``hashgrid``, a hash-grid encoding with two small MLPs and an occupancy grid that skips
    empty space (``model=fast``); or ``sdf``, a signed-distance + colour field for RGB-D
    mapping (``model=sdf``). A hashgrid field uses ``width``, ``dir_freqs``, the
    ``hash_*``, ``geo_features``, ``bound`` and ``occ_*`` fields, and one pass of ``n_coarse``
    samples per ray (``n_fine=0``). An sdf field uses ``width``, the ``hash_*``,
    ``geo_features``, ``blob_bins``, ``truncation``, ``bounds``, ``n_coarse`` (uniform samples
    per training ray), ``n_surface``, ``eval_samples``, the ``w_*`` loss weights and
    ``mesh_voxel``."""

    depth: int = 4
    """Number of hidden layers of the density trunk (paper NeRF: 8)."""

    width: int = 128
    """Hidden units per trunk layer (paper NeRF: 256); the view branch has width // 2."""

    skips: list[int] = field(default_factory=list)
    """Trunk layer indices after which γ(x) is concatenated again, each in [0, depth - 2].

    Paper NeRF: [4], i.e. the sixth layer sees 256 + 63 inputs."""

    pos_freqs: int = 10
    """Number E of octaves in the positional encoding of points (paper: 10)."""

    dir_freqs: int = 4
    """Number E of octaves in the encoding of view directions (paper: 4)."""

    use_viewdirs: bool = True
    """Colour depends on the view direction; if false, rgb comes from the trunk alone."""

    fine: bool = True
    """Train a separate fine network for the hierarchical pass (needs n_fine > 0)."""

    n_coarse: int = 64
    """Stratified samples per ray for the coarse pass (>= 2; >= 3 when n_fine > 0)."""

    n_fine: int = 64
    """Extra importance samples per ray for the hierarchical pass; 0 disables that pass."""

    perturb: bool = True
    """Jitter stratified samples within their strata in training (never at test time)."""

    raw_noise_std: float = 0.0
    """Std of Gaussian noise added to the density in training (NeRF regulariser; 0 = off)."""

    chunk: int = 8192
    """Rays per chunk when rendering full images (bounds memory, not the result)."""

    hash_levels: int = 8
    """Hash grid: resolution levels L."""

    hash_features: int = 2
    """Hash grid: features F per level and lattice point."""

    hash_log2_table: int = 14
    """Hash grid: log₂ of the table size per level T (levels whose lattice is smaller are
    stored densely). The tables hold most of the parameters, so T sets the bytes per message:
    about L · T · F · 4 bytes."""

    hash_base_res: int = 16
    """Hash grid: cells per side of the coarsest level."""

    hash_max_res: int = 256
    """Hash grid: cells per side of the finest level (levels in between grow geometrically)."""

    kernel: str = "fused"
    """Hash grid: the encoding's implementation, ``fused`` (a C++ operator built on first use
    into torch's extensions cache, several times faster on the CPU; falls back to
    ``reference`` with one warning where no compiler is found) or ``reference`` (plain
    PyTorch). Both give the same values and gradients."""

    geo_features: int = 15
    """Hash grid: features passed from the density MLP to the colour MLP."""

    bound: float = 1.5
    """Hash grid: the scene lies in [−bound, bound]³ (world units; Blender scenes fit in 1.5,
    NDC scenes in 1); density is 0 outside."""

    occ_resolution: int = 64
    """Occupancy grid: cells per side over the scene box."""

    occ_threshold: float = 0.5
    """Occupancy grid: density at or below which a cell is skipped (0.5: an opacity of 1.5 % per
    sample at 0.03 spacing, lego's 128 samples over [2, 6])."""

    occ_decay: float = 0.8
    """Occupancy grid: factor on the old estimate at each update, in (0, 1]. 0.8 empties a cell
    that stopped holding density within a few updates (0.95, instant-ngp's, took 45 rounds of
    lego to start skipping at all, for 4 times the step time until then)."""

    occ_every: int = 16
    """Occupancy grid: training steps between updates."""

    blob_bins: int = 16
    """SDF field: one-blob bins per axis of the smooth position encoding."""

    truncation: float = 0.1
    """SDF field: the truncation distance τ, scene units (metres for RGB-D scenes): the band
    around the measured surface where the SDF loss applies; ŝ is the distance in units of τ."""

    n_surface: int = 11
    """SDF field: extra samples per training ray within ±τ of the measured depth."""

    eval_samples: int = 256
    """SDF field: evenly spaced samples over [near, far] when searching a ray's first zero
    crossing (test-view depth and colour); the crossing is then interpolated linearly."""

    bounds: list[float] | None = None
    """SDF field: the scene box [x_min, y_min, z_min, x_max, y_max, z_max], scene units; null
    takes it from the data (the points every training depth map sees, padded by 2 τ)."""

    w_color: float = 5.0
    """SDF field: weight of the colour loss (Co-SLAM's)."""

    w_depth: float = 0.1
    """SDF field: weight of the rendered-depth loss (Co-SLAM's)."""

    w_sdf: float = 10.0
    """SDF field: weight of the SDF loss in the truncation band (ŝ in units of τ: Co-SLAM's 1000
    on distances in metres with τ = 0.1)."""

    w_free: float = 10.0
    """SDF field: weight of the free-space loss in front of the band (Co-SLAM's)."""

    mesh_voxel: float = 0.03
    """SDF field: grid spacing of marching cubes for the final mesh, scene units."""

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"model.name must be a non-empty string, got {self.name!r}")
        _check_min("depth", self.depth, 1)
        _check_min("width", self.width, 1)
        for skip in self.skips:
            if not _is_int(skip) or not 0 <= skip <= self.depth - 2:
                raise ValueError(
                    f"model.skips entries must lie in [0, depth - 2 = {self.depth - 2}], "
                    f"got skips={list(self.skips)!r}"
                )
        if len(set(self.skips)) != len(self.skips):
            raise ValueError(f"model.skips has duplicates: {list(self.skips)!r}")
        _check_min("pos_freqs", self.pos_freqs, 0)
        _check_min("dir_freqs", self.dir_freqs, 0)
        _check_min("n_coarse", self.n_coarse, 2)
        _check_min("n_fine", self.n_fine, 0)
        if self.n_fine > 0 and self.n_coarse < 3:
            raise ValueError(
                "model.n_coarse must be >= 3 when model.n_fine > 0 (the fine samples are drawn "
                f"from the weights of interior coarse samples), got n_coarse={self.n_coarse!r}"
            )
        if self.fine and self.n_fine == 0:
            raise ValueError(
                "model.n_fine must be > 0 when model.fine=True (or set model.fine=False), got 0"
            )
        if not 0.0 <= self.raw_noise_std < math.inf:
            raise ValueError(
                f"model.raw_noise_std must be finite and >= 0, got {self.raw_noise_std!r}"
            )
        _check_min("chunk", self.chunk, 1)
        if self.kind not in ("nerf", "hashgrid", "sdf"):
            raise ValueError(f"model.kind={self.kind!r} is not one of nerf, hashgrid, sdf")
        if self.kind == "hashgrid":
            self._check_hashgrid()
        if self.kind == "sdf":
            self._check_sdf()

    def _check_sdf(self) -> None:
        if self.n_fine or self.fine:
            raise ValueError(
                "model.kind=sdf samples around the measured depth instead of a fine pass: set "
                f"model.n_fine=0 model.fine=false, got n_fine={self.n_fine}, fine={self.fine}"
            )
        self._check_grid()
        for name, low in (("blob_bins", 1), ("n_surface", 0), ("eval_samples", 2)):
            _check_min(name, getattr(self, name), low)
        for name in ("truncation", "mesh_voxel"):
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or not 0.0 < value < math.inf:
                raise ValueError(f"model.{name} must be a finite number > 0, got {value!r}")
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

    def _check_hashgrid(self) -> None:
        if self.n_fine or self.fine:
            raise ValueError(
                "model.kind=hashgrid takes one pass of n_coarse samples per ray (the occupancy "
                f"grid skips empty space instead): set model.n_fine=0 model.fine=false, got "
                f"n_fine={self.n_fine}, fine={self.fine}"
            )
        self._check_grid()
        for name, low in (("occ_resolution", 1), ("occ_every", 1)):
            _check_min(name, getattr(self, name), low)
        if not 0.0 < self.bound < math.inf:
            raise ValueError(f"model.bound must be a finite number > 0, got {self.bound!r}")
        if not 0.0 <= self.occ_threshold < math.inf:
            raise ValueError(
                f"model.occ_threshold must be a finite number >= 0, got {self.occ_threshold!r}"
            )
        if not 0.0 < self.occ_decay <= 1.0:
            raise ValueError(f"model.occ_decay must be in (0, 1], got {self.occ_decay!r}")

    def _check_grid(self) -> None:
        for name, low in (
            ("hash_levels", 1), ("hash_features", 1), ("hash_log2_table", 4),
            ("hash_base_res", 1), ("geo_features", 1),
        ):  # fmt: skip
            _check_min(name, getattr(self, name), low)
        if self.hash_log2_table > 30:
            raise ValueError(f"model.hash_log2_table must be <= 30, got {self.hash_log2_table}")
        if not _is_int(self.hash_max_res) or self.hash_max_res < self.hash_base_res:
            raise ValueError(
                f"model.hash_max_res must be an integer >= hash_base_res={self.hash_base_res}, "
                f"got {self.hash_max_res!r}"
            )


def _check_min(name: str, value: int, minimum: int) -> None:
    """Raise ValueError unless `value` is an int (not bool) of at least `minimum`."""
    if not _is_int(value) or value < minimum:
        raise ValueError(f"model.{name} must be an integer >= {minimum}, got {value!r}")


def _is_int(value: object) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)
