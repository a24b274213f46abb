"""What every field kind's settings share, and the pieces several kinds reuse.

Each field kind has its own schema beside its class (``NeRFConfig`` in ``models/nerf.py``,
``FastFieldConfig`` in ``models/fast.py``, ``SDFConfig`` in ``models/sdf.py``), registered with
its builder in ``models.FIELDS``; ``conf/model/*.yaml`` are presets of one schema each. A key
that is not a setting of the chosen kind is refused before any agent starts.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import ClassVar

from ddnerf.models.hashgrid import KERNELS


@dataclass
class ModelConfig:
    """Settings every field kind has.

    Attributes:
        name: preset label (e.g. "tiny", "small", "nerf", "fast", "sdf"); recorded in results,
            not interpreted.
        kind: the field kind, a key of ``models.FIELDS``; fixed by the schema (choose a kind
            with ``model=<preset>``).
        chunk: rays per chunk when rendering whole images (bounds memory, not the result).
    """

    name: str = ""
    kind: str = ""
    chunk: int = 8192

    KIND: ClassVar[str] = ""
    """The kind this schema configures (``models.FIELDS`` key)."""
    TASK: ClassVar[str] = ""
    """The task that trains this kind of field (``tasks.TASKS`` key)."""
    RHO: ClassVar[float] = 1e-3
    """C-ADMM's ρ when ``algorithm.rho`` is null: ρ scales with the loss and the parameter
    count, so each kind carries the value its benchmarks chose."""

    def __post_init__(self) -> None:
        if not self.kind:
            self.kind = self.KIND
        if self.kind != self.KIND:
            raise ValueError(
                f"model.kind={self.kind!r} does not match the preset's field ({self.KIND}); "
                "choose the field with model=<preset>"
            )
        if not self.name:
            self.name = self.KIND
        if not isinstance(self.name, str):
            raise ValueError(f"model.name must be a non-empty string, got {self.name!r}")
        check_min("chunk", self.chunk, 1)


@dataclass
class RaySettings:
    """Sampling along a ray of a radiance field.

    Attributes:
        n_coarse: stratified samples per ray (>= 2).
        perturb: jitter the stratified samples within their strata in training (never at test
            time).
        raw_noise_std: std of Gaussian noise added to the density in training (NeRF's
            regulariser; 0 = off).
    """

    n_coarse: int = 64
    perturb: bool = True
    raw_noise_std: float = 0.0

    def check_rays(self) -> None:
        check_min("n_coarse", self.n_coarse, 2)
        if not 0.0 <= self.raw_noise_std < math.inf:
            raise ValueError(
                f"model.raw_noise_std must be finite and >= 0, got {self.raw_noise_std!r}"
            )


@dataclass
class HashGridSettings:
    """The multi-resolution hash grid (``models.hashgrid``) and the MLP width around it.

    Attributes:
        width: hidden units of the small MLPs.
        hash_levels: resolution levels L.
        hash_features: features F per level and lattice point.
        hash_log2_table: log₂ of the table size per level T (levels whose lattice is smaller
            are stored densely). The tables hold most of the parameters, so T sets the bytes
            per message: about L · T · F · 4 bytes.
        hash_base_res: cells per side of the coarsest level.
        hash_max_res: cells per side of the finest level (levels in between grow
            geometrically).
        geo_features: features passed from the geometry MLP to the colour MLP.
        kernel: the encoding's implementation, a key of ``hashgrid.KERNELS``: ``fused`` (a C++
            operator built on first use into torch's extensions cache; without a compiler, one
            warning and the reference) or ``reference`` (plain PyTorch); the same values.
    """

    width: int = 64
    hash_levels: int = 8
    hash_features: int = 2
    hash_log2_table: int = 14
    hash_base_res: int = 16
    hash_max_res: int = 256
    geo_features: int = 15
    kernel: str = "fused"

    def check_grid(self) -> None:
        if self.kernel not in KERNELS:
            raise ValueError(f"model.kernel must be one of {list(KERNELS)}, got {self.kernel!r}")
        check_min("width", self.width, 1)
        for name, low in (
            ("hash_levels", 1),
            ("hash_features", 1),
            ("hash_log2_table", 4),
            ("hash_base_res", 1),
            ("geo_features", 1),
        ):
            check_min(name, getattr(self, name), low)
        if self.hash_log2_table > 30:
            raise ValueError(f"model.hash_log2_table must be <= 30, got {self.hash_log2_table}")
        if not is_int(self.hash_max_res) or self.hash_max_res < self.hash_base_res:
            raise ValueError(
                f"model.hash_max_res must be an integer >= hash_base_res={self.hash_base_res}, "
                f"got {self.hash_max_res!r}"
            )


REFINE_MODES = ("none", "frames", "frames+frame")
"""``model.refine_poses``: keep the given poses, refine each frame's, or each frame's and each
robot's frame in the team's (``tasks.refine``)."""


@dataclass
class PoseSettings:
    """Refining the given camera poses jointly with the field, each agent its own (the
    corrections never leave the agent: ``tasks.refine``).

    Attributes:
        refine_poses: one of ``REFINE_MODES`` (the kind may allow fewer: ``REFINE``).
    """

    refine_poses: str = "none"

    REFINE: ClassVar[tuple[str, ...]] = REFINE_MODES
    """The modes this kind can refine."""

    def check_poses(self) -> None:
        if self.refine_poses not in self.REFINE:
            raise ValueError(
                f"model.refine_poses={self.refine_poses!r} is unknown for model.kind="
                f"{getattr(self, 'kind', '')}; valid: {list(self.REFINE)}"
            )


@dataclass
class PoseWindow:
    """A radiance field's pose refinement: Adam's steps on the photometric loss's gradient, and
    BARF's coarse-to-fine window on the field's position encoding: the encoding's levels
    (hash-grid levels, or octaves) fade in over the run's progress, so that poses settle on the
    coarse image before fine detail locks them in.

    Attributes:
        pose_lr: Adam's step size of the pose corrections, radians and scene units per step
            (decays tenfold over the run, log-linearly, as the field's).
        coarse_to_fine: [start, end] fractions of the run, 0 <= start < end <= 1: no level but
            the input before ``start``, every level from ``end`` on (BARF: [0.1, 0.5]); null:
            every level from the start. Only with ``refine_poses`` other than none.
    """

    pose_lr: float = 1e-3
    coarse_to_fine: list[float] | None = field(default_factory=lambda: [0.1, 0.5])

    def check_window(self) -> None:
        check_positive("pose_lr", self.pose_lr)
        w = self.coarse_to_fine
        if w is None:
            return
        ok = (
            isinstance(w, (list, tuple))
            and len(w) == 2
            and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in w)
        )
        if not ok or not 0.0 <= w[0] < w[1] <= 1.0:
            raise ValueError(
                f"model.coarse_to_fine must be null or [start, end] with 0 <= start < end <= 1, "
                f"got {w!r}"
            )


def check_min(name: str, value: int, minimum: int) -> None:
    """Raise ValueError unless `value` is an int (not bool) of at least `minimum`."""
    if not is_int(value) or value < minimum:
        raise ValueError(f"model.{name} must be an integer >= {minimum}, got {value!r}")


def check_positive(name: str, value: float) -> None:
    """Raise ValueError unless `value` is a finite number > 0."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"model.{name} must be a finite number > 0, got {value!r}")
    if not 0.0 < value < math.inf:
        raise ValueError(f"model.{name} must be a finite number > 0, got {value!r}")


def is_int(value: object) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)
