"""Tracking a robot's frames against its own map: Gauss–Newton steps of the pose corrections of
``tasks.refine`` in RGB-D mapping (``model.pose_solver=track``).

# Shapes: M measured points, K frames tracked in a step, N frames of the agent.

After each primal step of the field, an agent takes one tracking step: ``TRACK_FRAMES`` of the
keyframes it holds, drawn at random (not the newest, which the map is still learning),
``TRACK_RAYS`` measured pixels of each. A pixel of measured depth D along the corrected ray
``o + t d`` is the surface point ``x = o + D d``; the map's signed distance there,
``r = τ ŝ(x)`` (metres), is its residual, and the map's normal ``n = τ ∇ŝ(x)`` its direction
(point-to-plane, as in KinectFusion's ICP, with the map's SDF in place of a second scan). A
left twist δ = (ω, v) of frame k about its pivot moves x by ``R_F (ω × y + v)`` (y: x in the
frame's pivot-centred coordinates before its robot's frame F), so the residual's Jacobian is
``[y × m, m]`` with ``m = R_Fᵀ n``. Per frame, the damped normal equations

    (2 Jᵀ W J / σ² + H_prior + λ diag + μ I) δ = −(2 Jᵀ W r / σ² + ∇_ξ prior)

give its step; W is Huber's weight (``HUBER``) on points inside the truncation band, σ the
depth's noise scale (``SIGMA``). The odometry prior (``models.poses.odometry_prior``) enters by
block Jacobi: its gradient at the current corrections and ``2 Σ w`` of the frame's two links on
the diagonal. A robot's frame F is not learned here (``model.pose_solver=track`` refines
``frames`` only); a fixed F (``model.frame_start``) enters the Jacobian.

Unlike Adam's normalised steps, a Gauss–Newton step is as large as the misfit it explains: where
the poses are right the residuals are the map's noise and the corrections stay put, and where
the map does not see a direction (a wall along a corridor) the damping holds it.

Frames that have not arrived yet take the correction of their trajectory's newest frame held
(``PoseRefiner.arrive``, as for the default solver): an odometry's error grows along its path,
so the next frame starts where the last one was corrected to.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from torch import Tensor

from ddnerf.data.stream import FrameStream, RGBDBatcher
from ddnerf.models.poses import rigid_inverse, se3_exp, se3_log
from ddnerf.tasks.refine import PoseRefiner

TRACK_FRAMES = 8
"""Keyframes tracked per step, drawn at random from those held."""

TRACK_RAYS = 64
"""Measured pixels per frame tracked in a step."""

SIGMA = 0.01
"""The residual's noise scale, metres (a depth camera's at 1–3 m, and the map's)."""

HUBER = 0.02
"""Huber's threshold on a residual, metres: larger misfits count linearly."""

DAMPING = 1e-2
"""λ, Levenberg–Marquardt's weight on the normal equations' diagonal."""

MIN_POINTS = 16
"""A frame with fewer residuals in the band takes no step."""

MAX_STEP = (0.01, 0.02)
"""The largest step of a frame per tracking step: radians, metres (a trust region)."""


def point_jacobians(points: Tensor, normals: Tensor) -> Tensor:
    """``[y × m, m]`` [M, 6]: the derivative of a point-to-plane residual ``m · y`` with
    respect to a left twist (ω, v) that moves the point y [M, 3] by ``ω × y + v``, m [M, 3] the
    plane's normal (both in the twist's coordinates)."""
    return torch.cat([torch.linalg.cross(points, normals), normals], -1)


def normal_equations(
    jac: Tensor, residual: Tensor, weight: Tensor, group: Tensor, groups: int
) -> tuple[Tensor, Tensor, Tensor]:
    """Per group, ``H = 2 Σ w J Jᵀ / σ²`` [G, P, P], ``g = 2 Σ w J r / σ²`` [G, P] and the count
    of points [G], of residuals r [M], weights w [M] and Jacobians J [M, P] of points in groups
    ``group`` [M] (int64 in [0, G))."""
    p = jac.shape[1]
    scale = 2.0 / SIGMA**2
    outer = (weight[:, None, None] * jac[:, :, None] * jac[:, None, :]).reshape(-1, p * p)
    h = jac.new_zeros(groups, p * p).index_add_(0, group, outer).reshape(groups, p, p)
    g = jac.new_zeros(groups, p).index_add_(0, group, (weight * residual)[:, None] * jac)
    count = jac.new_zeros(groups).index_add_(0, group, torch.ones_like(residual))
    return scale * h, scale * g, count


def damped_steps(h: Tensor, g: Tensor, count: Tensor, min_points: int = MIN_POINTS) -> Tensor:
    """Levenberg–Marquardt's δ [G, P] of ``(H + λ diag H + μ I) δ = −g`` per group, zero for
    groups of fewer than ``min_points`` points; μ keeps a direction no point sees at rest."""
    eye = torch.eye(h.shape[1], dtype=h.dtype, device=h.device)
    diag = torch.diagonal(h, dim1=-2, dim2=-1)
    mu = 1e-6 * diag.mean(-1).clamp_min(1.0)
    a = h + DAMPING * torch.diag_embed(diag) + mu[:, None, None] * eye
    step = -torch.linalg.solve(a, g[:, :, None])[:, :, 0]
    return torch.where((count >= min_points)[:, None], step, torch.zeros_like(step))


def trust_scale(rotation: Tensor, shift: Tensor) -> Tensor:
    """The factor [K] (<= 1) that brings steps of rotation (radians) and shift (metres) [K]
    within ``MAX_STEP``, each step scaled as a whole."""
    over = torch.maximum(rotation / MAX_STEP[0], shift / MAX_STEP[1])
    return 1.0 / over.clamp_min(1.0)


def huber_weights(residual: Tensor, threshold: float = HUBER) -> Tensor:
    """Huber's IRLS weight [M] of residuals [M]: 1 within the threshold, threshold / |r| beyond."""
    r = residual.abs()
    return torch.where(r <= threshold, torch.ones_like(r), threshold / r.clamp_min(1e-12))


class Tracker:
    """One agent's Gauss–Newton tracking steps (module doc): the ``LocalVariables`` the
    algorithm steps after the field's every primal step.

    Args:
        refiner: the agent's pose variables (its corrections and robots' frames).
        field: the SDF field (``models.sdf.SDFField``): ``distance`` in units of ``truncation``.
        batcher: the measured rays of the agent's training views (the refiner's frames, in
            order), shared with the field's loss; its generator draws the frames and pixels.
        stream: which frames are held in each round.
    """

    def __init__(
        self,
        refiner: PoseRefiner,
        field,
        batcher: RGBDBatcher,
        stream: FrameStream,
    ) -> None:
        self.refiner, self.field, self.stream = refiner, field, stream
        self.batcher, self.generator = batcher, batcher.generator
        self.truncation = float(field.truncation)
        self.links = link_weights(refiner.given, refiner.segments, refiner.prior_weight)

    def zero_grad(self) -> None:
        """Nothing: the tracking step computes its own derivatives."""

    def frames(self) -> np.ndarray:
        """The frames of this step: up to ``TRACK_FRAMES`` keyframes held, not the newest
        (``stream.current``, which the map is only learning: tracked against a map that has not
        learnt them yet, they pulled apartment 1's trajectories 3–15 cm off), unless offline."""
        current, keys = self.stream.current
        if self.stream.online:
            keys = np.setdiff1d(keys, current)
        pick = torch.randperm(len(keys), generator=self.generator)[:TRACK_FRAMES].numpy()
        return np.unique(keys[pick])

    def step(self) -> None:
        """One tracking step of this step's frames."""
        refiner = self.refiner
        frames = [f for f in self.frames() if self.batcher.counts[f] > 0]
        if not frames:
            return
        batch = self.batcher.per_frame(frames, TRACK_RAYS)
        with torch.no_grad():
            robots = torch.stack([f.transform() for f in refiner.frames])[refiner.owner]
            motions = refiner.motions()
            origins, dirs = refiner.move(batch.origins, batch.dirs, batch.frame, motions)
            points = origins + batch.depth[:, None] * dirs
        points.requires_grad_(True)
        with torch.enable_grad():
            s = self.field.distance(points)
            (grad,) = torch.autograd.grad(s.sum(), points)
        inside = s.detach().abs() < 1.0
        if not bool(inside.any()):
            return
        x, r = points.detach()[inside], self.truncation * s.detach()[inside]
        n, frame = self.truncation * grad[inside], batch.frame[inside]
        self._frame_steps(x, n, r, huber_weights(r), frame, robots)

    def _frame_steps(
        self, x: Tensor, n: Tensor, r: Tensor, w: Tensor, frame: Tensor, robots: Tensor
    ) -> None:
        """One damped Gauss–Newton step of every tracked frame's correction, its robot's frame
        ``robots`` [N, 4, 4] per frame as the step found it."""
        c = self.refiner.corrections
        if c.fixed:
            return
        frames, group = torch.unique(frame, return_inverse=True)
        inv = rigid_inverse(robots[frame])  # x = F P exp(ξ) P⁻¹ T p: y = F⁻¹ x − pivot
        y = (inv[:, :3, :3] @ x[:, :, None])[:, :, 0] + inv[:, :3, 3] - c.pivots[frame]
        m = (inv[:, :3, :3] @ n[:, :, None])[:, :, 0]  # R_Fᵀ n
        h, g, count = normal_equations(point_jacobians(y, m), r, w, group, len(frames))
        ph, pg = self._prior_terms(frames)
        step = damped_steps(h + ph, g + pg, count)
        step = step * trust_scale(step[:, :3].norm(dim=-1), step[:, 3:].norm(dim=-1))[:, None]
        step = step * c.free[frames][:, None]  # a trajectory's first frame holds the gauge
        with torch.no_grad():
            xi = c.xi.detach()[frames]
            c.xi[frames] = se3_log(se3_exp(step) @ se3_exp(xi)).to(c.xi.dtype)

    def _prior_terms(self, frames: Tensor) -> tuple[Tensor, Tensor]:
        """The odometry prior's block-Jacobi terms of ``frames`` [K]: ``2 Σ w`` of each frame's
        links on the diagonal [K, 6, 6] and the prior's gradient in its twist [K, 6]."""
        refiner, eye = self.refiner, torch.eye(6).repeat(len(frames), 1, 1)
        if not refiner.prior_weight:
            return eye * 0, torch.zeros(len(frames), 6)
        with torch.enable_grad():
            (grad,) = torch.autograd.grad(refiner.prior(), refiner.corrections.xi)
        return 2 * self.links[frames][:, None, None] * eye, grad[frames]


def link_weights(given: Tensor, segments: Sequence[tuple[int, int]], prior: float) -> Tensor:
    """Per frame [N], the summed odometry-prior weight ``w / d`` of its links to the frames
    before and after it in its trajectory (``models.poses.odometry_prior``'s weights)."""
    out = torch.zeros(len(given))
    for a, b in segments:
        if b - a < 2:
            continue
        d = (given[a + 1 : b, :3, 3] - given[a : b - 1, :3, 3]).norm(dim=-1).clamp_min(1e-2)
        out[a : b - 1] += prior / d
        out[a + 1 : b] += prior / d
    return out
