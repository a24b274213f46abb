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
    """Preset label, e.g. "tiny", "small" or "nerf"; recorded in results, not interpreted."""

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


def _check_min(name: str, value: int, minimum: int) -> None:
    """Raise ValueError unless `value` is an int (not bool) of at least `minimum`."""
    if not _is_int(value) or value < minimum:
        raise ValueError(f"model.{name} must be an integer >= {minimum}, got {value!r}")


def _is_int(value: object) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)
