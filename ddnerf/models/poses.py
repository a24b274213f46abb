"""Pose variables: a learnable se(3) correction per frame of an agent, one rigid transform for a
robot's whole trajectory (its frame in the team's frame), the odometry prior that keeps a
refined trajectory's shape, and BARF's coarse-to-fine window on an encoding's levels.

# Shapes: N twists or poses, B poses of a batch, K frames of an agent, L encoding levels.

A twist ξ = (ω, v) [N, 6] puts the rotation first (ω: axis × angle in radians, as BARF's
``se3_to_SE3``), then v (scene units; the translation is t = V v). Poses are camera-to-world
[N, 4, 4] (Blender convention, as ``Views``). Every function has finite gradients at the
identity: small angles take Taylor series in θ², so no 0/0 is formed.

Note:
    Shapes and settings are checked (ValueError naming the argument); tensors on the training
    path (twists, poses) are not checked for NaN, which would cost a device sync every step.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import torch
from torch import Tensor, nn

SMALL_ANGLE = 0.1
"""θ (rad) below which ``exp_coefficients`` uses Taylor series to θ⁶: truncation < 3e-14."""

SMALL_SINE = 1e-2
"""sin θ below which ``so3_log`` uses the series of arcsin(s)/s to s⁶: truncation < 1e-17."""

FRAME_KINDS = ("se3", "gravity-aligned")
"""``RobotFrame`` kinds: full SE(3) (6 parameters) or yaw about the up axis + translation (4)."""

ANCHORS = ("first", "mean", "none")
"""How ``FrameCorrections`` fixes the gauge (see there)."""


def skew(w: Tensor) -> Tensor:
    """``[ω]×`` [N, 3, 3] of ω [N, 3]: the matrix with ``[ω]× x = ω × x``."""
    x, y, z = w.unbind(-1)
    o = torch.zeros_like(x)
    return torch.stack([o, -z, y, z, o, -x, -y, x, o], -1).reshape(*w.shape[:-1], 3, 3)


def exp_coefficients(theta2: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """``A = sin θ / θ``, ``B = (1 − cos θ) / θ²``, ``C = (θ − sin θ) / θ³`` [N] from θ² [N].

    Below θ = ``SMALL_ANGLE``: ``A = 1 − θ²/6 + θ⁴/120 − θ⁶/5040``,
    ``B = 1/2 − θ²/24 + θ⁴/720 − θ⁶/40320``, ``C = 1/6 − θ²/120 + θ⁴/5040 − θ⁶/362880``; the
    closed forms are evaluated at a safe θ = 1 there, so neither branch's gradient is 0/0.
    B is ``(sin(θ/2) / (θ/2))² / 2``, which has no cancellation.
    """
    small = theta2 < SMALL_ANGLE**2
    x = torch.where(small, theta2, torch.zeros_like(theta2))
    theta = torch.sqrt(torch.where(small, torch.ones_like(theta2), theta2))
    a_series = 1 - x / 6 * (1 - x / 20 * (1 - x / 42))
    b_series = 0.5 - x / 24 * (1 - x / 30 * (1 - x / 56))
    c_series = 1 / 6 - x / 120 * (1 - x / 42 * (1 - x / 72))
    half = torch.sin(theta / 2) / (theta / 2)
    a = torch.where(small, a_series, torch.sin(theta) / theta)
    b = torch.where(small, b_series, 0.5 * half * half)
    c = torch.where(small, c_series, (theta - torch.sin(theta)) / theta**3)
    return a, b, c


def so3_exp(omega: Tensor) -> Tensor:
    """Rodrigues: ``R = I + A [ω]× + B [ω]×²`` [N, 3, 3] of ω [N, 3] (rotation by θ = |ω| about
    ω / θ)."""
    _check_shape(omega, "omega", (3,))
    k = skew(omega)
    a, b, _ = exp_coefficients((omega * omega).sum(-1))
    return _eye(3, omega) + a[:, None, None] * k + b[:, None, None] * (k @ k)


def left_jacobian(omega: Tensor) -> Tensor:
    """SO(3)'s left Jacobian ``V = I + B [ω]× + C [ω]×²`` [N, 3, 3] of ω [N, 3]."""
    k = skew(omega)
    _, b, c = exp_coefficients((omega * omega).sum(-1))
    return _eye(3, omega) + b[:, None, None] * k + c[:, None, None] * (k @ k)


def rigid(r: Tensor, t: Tensor) -> Tensor:
    """``[R t; 0 1]`` [N, 4, 4] of R [N, 3, 3] and t [N, 3]."""
    bottom = torch.cat([torch.zeros_like(r[:, :1, :]), torch.ones_like(r[:, :1, :1])], -1)
    return torch.cat([torch.cat([r, t[:, :, None]], -1), bottom], -2)


def se3_exp(xi: Tensor) -> Tensor:
    """``exp(ξ) = [R  V v; 0 1]`` [N, 4, 4] of ξ = (ω, v) [N, 6]: R = ``so3_exp(ω)``, V =
    ``left_jacobian(ω)``. ``exp(0) = I``, with finite gradients there."""
    _check_shape(xi, "xi", (6,))
    omega, v = xi[:, :3], xi[:, 3:]
    return rigid(so3_exp(omega), (left_jacobian(omega) @ v[:, :, None])[:, :, 0])


def so3_log(r: Tensor) -> Tensor:
    """ω [N, 3] with ``so3_exp(ω) = R`` for R [N, 3, 3] of angle θ < π:
    ``ω = θ / (2 sin θ) · (R₃₂ − R₂₃, R₁₃ − R₃₁, R₂₁ − R₁₂)``, ``θ = atan2(sin θ, cos θ)``,
    ``sin θ = |R₃₂ − R₂₃, …| / 2``, ``cos θ = (tr R − 1) / 2``.

    Below sin θ = ``SMALL_SINE`` (cos θ > 0), ``θ / sin θ = arcsin(s)/s = 1 + s²/6 + 3s⁴/40 +
    5s⁶/112``, so the gradient at R = I is finite. Near θ = π the axis is lost (R − Rᵀ → 0):
    meant for the small residuals of ``odometry_prior``.
    """
    _check_shape(r, "r", (3, 3))
    v = torch.stack([r[:, 2, 1] - r[:, 1, 2], r[:, 0, 2] - r[:, 2, 0], r[:, 1, 0] - r[:, 0, 1]], -1)
    s2 = (v * v).sum(-1) / 4
    cos = (r.diagonal(dim1=-2, dim2=-1).sum(-1) - 1) / 2
    small = (s2 < SMALL_SINE**2) & (cos > 0)
    x = torch.where(small, s2, torch.zeros_like(s2))
    s = torch.sqrt(torch.where(small, torch.ones_like(s2), s2))
    series = 1 + x / 6 + 3 * x * x / 40 + 5 * x**3 / 112
    ratio = torch.where(small, series, torch.atan2(s, cos) / s)
    return 0.5 * ratio[:, None] * v


def se3_log(t: Tensor) -> Tensor:
    """ξ = (ω, v) [N, 6] with ``se3_exp(ξ) = T`` for T [N, 4, 4] of angle < π: ω = log R, v =
    V⁻¹ t with V = ``left_jacobian(ω)`` (solved, not inverted)."""
    _check_shape(t, "t", (4, 4))
    omega = so3_log(t[:, :3, :3])
    v = torch.linalg.solve(left_jacobian(omega), t[:, :3, 3:])[:, :, 0]
    return torch.cat([omega, v], -1)


def rigid_inverse(t: Tensor) -> Tensor:
    """``T⁻¹ = [Rᵀ  −Rᵀ t; 0 1]`` [N, 4, 4] of a rigid T [N, 4, 4]."""
    rt = t[:, :3, :3].transpose(1, 2)
    return rigid(rt, -(rt @ t[:, :3, 3:])[:, :, 0])


class FrameCorrections(nn.Module):
    """One learnable se(3) correction ξ_k per frame of an agent, zeros at the start (the
    identity): corrected camera-to-world poses ``T'_k = P_k exp(ξ_k) P_k⁻¹ · T_k``, with P_k the
    translation to the frame's pivot p_k (the world origin by default).

    Left-multiplied, in the world frame: the loss's gradient arrives in world coordinates (the
    ray origins, directions and sample points the field sees), and a left twist moves them by
    ``ω × (x − p) + v`` whatever the camera's orientation, so every frame's ξ is scaled alike
    and Adam's per-coordinate steps mean the same motion for all of them; it also composes with
    ``RobotFrame``, which acts on the same side (``F · exp(ξ_k) · T_k``), and a drift is an
    error of the trajectory in the world. With each frame's own camera centre as its pivot the
    rotation turns the camera in place and v moves it: the two are not coupled by the camera's
    distance to the origin.

    The gauge (``anchor``): a field and every pose moved by one rigid transform render the same
    images, so something must hold the frames in place. ``"first"`` fixes ξ_k = 0 at the frames
    of ``firsts`` (a trajectory's first frame: odometry starts where the robot is, in its own
    frame); ``"mean"`` uses ``ξ_k − mean_k ξ`` (photos with zero-mean pose errors); ``"none"``
    leaves every ξ_k free.

    Args:
        n_frames: K, frames of the agent (>= 1).
        fixed: no correction: ξ is a zero buffer (no parameters) and the poses pass unchanged.
        pivots: p [K, 3], each frame's pivot; None: the origin.
        anchor: one of ``ANCHORS``.
        firsts: the frames ``anchor="first"`` holds fixed (default: frame 0).
    """

    def __init__(
        self,
        n_frames: int,
        fixed: bool = False,
        pivots: Tensor | np.ndarray | None = None,
        anchor: str = "none",
        firsts: Sequence[int] = (0,),
    ) -> None:
        super().__init__()
        if isinstance(n_frames, bool) or not isinstance(n_frames, int) or n_frames < 1:
            raise ValueError(f"n_frames must be an int >= 1, got {n_frames!r}")
        if anchor not in ANCHORS:
            raise ValueError(f"anchor must be one of {ANCHORS}, got {anchor!r}")
        self.fixed, self.anchor = bool(fixed), anchor
        _variable(self, (n_frames, 6), self.fixed)
        p = torch.zeros(n_frames, 3) if pivots is None else torch.as_tensor(pivots).float()
        _check_shape(p, "pivots", (3,))
        if len(p) != n_frames:
            raise ValueError(f"pivots has {len(p)} rows for {n_frames} frames")
        self.register_buffer("pivots", p.to(torch.get_default_dtype()))
        free = torch.ones(n_frames)
        if anchor == "first":
            free[torch.as_tensor(list(firsts), dtype=torch.int64)] = 0.0
        self.register_buffer("free", free)

    def twists(self) -> Tensor:
        """ξ [K, 6] as the gauge leaves it (see ``anchor``)."""
        if self.anchor == "mean":
            return self.xi - self.xi.mean(0, keepdim=True)
        return self.xi * self.free[:, None] if self.anchor == "first" else self.xi

    def transforms(self, index: Tensor) -> Tensor:
        """``P_k exp(ξ_k) P_k⁻¹`` [B, 4, 4] of the frames ``index`` [B]."""
        if index.ndim != 1 or index.dtype not in (torch.int32, torch.int64):
            raise ValueError(f"index must be integer [B], got {index.dtype} {tuple(index.shape)}")
        return about(se3_exp(self.twists()[index]), self.pivots[index])

    def forward(self, poses: Tensor, index: Tensor) -> Tensor:
        """``T'_b`` [B, 4, 4] of poses [B, 4, 4] and frame indices [B]."""
        _check_shape(poses, "poses", (4, 4))
        if index.shape != poses.shape[:1] or index.dtype not in (torch.int32, torch.int64):
            got = f"{index.dtype} {tuple(index.shape)} for poses {tuple(poses.shape)}"
            raise ValueError(f"index must be integer [B] for poses [B, 4, 4], got {got}")
        return poses if self.fixed else self.transforms(index).to(poses.dtype) @ poses


def about(step: Tensor, pivots: Tensor) -> Tensor:
    """``P step P⁻¹`` [N, 4, 4] with P the translation to each pivot [N, 3]: the rigid motion
    ``step`` [N, 4, 4] as seen from the pivot (its rotation turns about the pivot)."""
    r, t = step[:, :3, :3], step[:, :3, 3]
    p = pivots.to(step.dtype)
    return rigid(r, t + p - (r @ p[:, :, None])[:, :, 0])


class RobotFrame(nn.Module):
    """One rigid transform F for a robot's whole trajectory, the robot's frame in the team's:
    ``F = exp(ξ) · F₀`` (``se3``, ξ [6]) or ``F = [Rot(u, ψ)  t; 0 1] · F₀``
    (``gravity-aligned``: yaw ψ about the world's up axis u, translation t; 4 parameters, whose
    rotation keeps u, so no roll or pitch is learned), F₀ the starting guess, the step seen
    from a pivot p (``about``: its rotation turns about p; the origin by default, a robot's
    first camera centre in training). Zeros at the start: F = F₀. ``forward(poses) = F ·
    poses``, on the same side as ``FrameCorrections``.

    Args:
        start: F₀, a rigid 4x4 (array or tensor); None: the identity.
        kind: one of ``FRAME_KINDS``.
        fixed: the gauge (one robot fixes the team's frame): F stays F₀, no parameters.
        up: the world's up axis u (the generated scenes: z), normalised here.
        pivot: p [3], where the step's rotation turns; None: the origin.
    """

    def __init__(
        self,
        start: Tensor | np.ndarray | None = None,
        kind: str = "se3",
        fixed: bool = False,
        up: Sequence[float] = (0.0, 0.0, 1.0),
        pivot: Sequence[float] | Tensor | None = None,
    ) -> None:
        super().__init__()
        if kind not in FRAME_KINDS:
            raise ValueError(f"kind must be one of {FRAME_KINDS}, got {kind!r}")
        self.kind, self.fixed = kind, bool(fixed)
        self.register_buffer("start", _checked_start(start))
        u = torch.as_tensor(up, dtype=torch.float64)
        if u.shape != (3,) or not bool(torch.isfinite(u).all()) or float(u.norm()) < 1e-9:
            raise ValueError(f"up must be a finite nonzero 3-vector, got {up!r}")
        self.register_buffer("up", (u / u.norm()).to(torch.get_default_dtype()))
        _variable(self, (6 if kind == "se3" else 4,), self.fixed)
        p = torch.zeros(3) if pivot is None else torch.as_tensor(pivot, dtype=torch.float64)
        if p.shape != (3,) or not bool(torch.isfinite(p).all()):
            raise ValueError(f"pivot must be a finite 3-vector, got {pivot!r}")
        self.register_buffer("pivot", p.to(torch.get_default_dtype()))

    def transform(self) -> Tensor:
        """F [4, 4]: F₀ itself when ``fixed``."""
        if self.fixed:
            return self.start
        xi = self.xi.to(self.start.dtype)
        if self.kind == "se3":
            step = se3_exp(xi[None])[0]
        else:
            step = rigid(so3_exp(xi[None, :1] * self.up.to(xi.dtype)), xi[None, 1:])[0]
        return about(step[None], self.pivot[None])[0] @ self.start

    def forward(self, poses: Tensor) -> Tensor:
        """``F · poses`` [B, 4, 4] of poses [B, 4, 4]."""
        _check_shape(poses, "poses", (4, 4))
        return self.transform().to(poses.dtype) @ poses


def odometry_prior(
    corrected: Tensor, given: Tensor, weight_per_metre: float, eps: float = 1e-2
) -> Tensor:
    """``Σ_k w_k |log(Δg_k⁻¹ Δc_k)|²`` (a scalar) over consecutive frames k, k+1 of one
    trajectory, with ``Δ_k = T_k⁻¹ T_{k+1}`` of the corrected (c) and given (g) poses [N, 4, 4]
    and ``w_k = weight_per_metre / max(d_k, eps)``, ``d_k = |c_{k+1} − c_k|`` the given step's
    length.

    ``weight_per_metre`` is the weight of the residual of a step exactly one metre (scene unit)
    long; a step of d gets 1/d of it, the inverse variance of an odometry whose error is a random
    walk (variance ∝ distance): for an error of σ over one metre, ``1 / σ²``. The residual
    ``log(·) = (ω, v)`` adds radians and metres in one norm (1 rad weighs as 1 m). Steps
    shorter than ``eps`` count as ``eps`` long, so turning in place gets a finite weight.
    Only relative motions enter: ``corrected = A · given`` for any one rigid A gives 0, the
    prior constrains the trajectory's shape, not its placement (that is ``RobotFrame``'s).
    """
    _check_shape(corrected, "corrected", (4, 4))
    _check_shape(given, "given", (4, 4))
    if corrected.shape != given.shape:
        raise ValueError(f"given {list(given.shape)} must match corrected {list(corrected.shape)}")
    _check_number(weight_per_metre, "weight_per_metre", low=0.0)
    _check_number(eps, "eps", low=0.0, strict=True)
    if len(given) < 2:
        return corrected.sum() * 0
    dc = rigid_inverse(corrected[:-1]) @ corrected[1:]
    dg = rigid_inverse(given[:-1]) @ given[1:]
    residual = se3_log(rigid_inverse(dg) @ dc)
    length = dg[:, :3, 3].norm(dim=-1).clamp_min(eps)
    return (weight_per_metre / length * (residual * residual).sum(-1)).sum()


def coarse_to_fine_weights(
    progress: float, n_levels: int, start: float = 0.1, end: float = 0.5
) -> Tensor:
    """BARF's window (Lin et al. 2021, eq. 14) [L]: the weight of encoding level l at training
    progress α ∈ [0, 1], ``w_l = (1 − cos(π · clamp(β − l, 0, 1))) / 2`` with
    ``β = (α − start) / (end − start) · L``: 0 for every level before ``start``, level l fading
    in while β crosses [l, l + 1], all ones from ``end`` on. Each weight multiplies its level's
    sin and cos features (BARF's defaults: start 0.1, end 0.5)."""
    _check_number(progress, "progress", low=0.0, high=1.0)
    _check_number(start, "start", low=0.0, high=1.0)
    _check_number(end, "end", low=0.0, high=1.0)
    if isinstance(n_levels, bool) or not isinstance(n_levels, int) or n_levels < 1:
        raise ValueError(f"n_levels must be an int >= 1, got {n_levels!r}")
    if start >= end:
        raise ValueError(f"start must be < end, got start={start!r}, end={end!r}")
    beta = (progress - start) / (end - start) * n_levels
    ramp = [min(max(beta - level, 0.0), 1.0) for level in range(n_levels)]
    return torch.tensor([(1 - math.cos(math.pi * r)) / 2 for r in ramp])


def _eye(n: int, like: Tensor) -> Tensor:
    return torch.eye(n, dtype=like.dtype, device=like.device)


def _variable(module: nn.Module, size: tuple[int, ...], fixed: bool) -> None:
    """``module.xi``: zeros [*size], a parameter, or a buffer (no gradient) when ``fixed``."""
    xi = torch.zeros(size)
    if fixed:
        module.register_buffer("xi", xi)
    else:
        module.register_parameter("xi", nn.Parameter(xi))


def _check_shape(x: Tensor, name: str, tail: tuple[int, ...]) -> None:
    if not isinstance(x, Tensor) or x.ndim != 1 + len(tail) or tuple(x.shape[1:]) != tail:
        shape = tuple(x.shape) if isinstance(x, Tensor) else type(x).__name__
        raise ValueError(f"{name} must be a tensor [N, {', '.join(map(str, tail))}], got {shape}")


def _check_number(
    value: float, name: str, low: float, high: float = math.inf, strict: bool = False
) -> None:
    ok = isinstance(value, (int, float)) and math.isfinite(value) and low <= value <= high
    if not ok or (strict and value == low):
        bound = f"> {low}" if strict else f"in [{low}, {high}]"
        raise ValueError(f"{name} must be a finite number {bound}, got {value!r}")


def _checked_start(start: Tensor | np.ndarray | None) -> Tensor:
    """F₀ as a [4, 4] tensor of the default dtype, else ValueError naming ``start``."""
    s = torch.as_tensor(np.eye(4) if start is None else start).detach().to("cpu", torch.float64)
    if s.shape != (4, 4) or not bool(torch.isfinite(s).all()):
        raise ValueError(f"start must be a finite 4x4 matrix, got shape {tuple(s.shape)}")
    r, row = s[:3, :3], torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=s.dtype)
    orthonormal = torch.allclose(r.T @ r, torch.eye(3, dtype=s.dtype), atol=1e-5)
    if not (orthonormal and torch.equal(s[3], row) and float(torch.linalg.det(r)) > 0):
        raise ValueError(f"start must be rigid (RᵀR = I, det R = 1, [0 0 0 1]): {s.tolist()}")
    return s.to(torch.get_default_dtype())
