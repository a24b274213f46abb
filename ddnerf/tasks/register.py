"""Placing a robot's frame in the team's: its depth registered against its neighbours' maps
(``model.refine_poses=frames+frame``, RGB-D mapping, team runs).

# Shapes: M measured points, S samples along a ray.

A robot's own map cannot see its frame's offset: the map is fit to the robot's own data, in the
robot's frame. Its neighbours' maps can: where a neighbour mapped the same walls, they stand
where the neighbour saw them, in the neighbour's frame (robot 0's is the team's). So, each round
a robot hears its neighbours' weights, it loads each into a copy of its field and takes
``ITERATIONS`` Gauss–Newton steps of its frame F (``models.poses.RobotFrame``):

- **association, projective**: ``REGISTER_FRAMES`` frames held, ``REGISTER_RAYS`` measured
  pixels each; along each pixel's corrected ray, the neighbour's surface is searched within
  ``WINDOW`` of the measured depth D (``surface_crossings``: the crossing from free space
  into the surface nearest to D, as the neighbour's own rays would meet it), as in KinectFusion's
  projective ICP, with the neighbour's map in place of a rendered model;
- **residual, point-to-plane**: the measured point x = o + D d against the crossing q, along
  the neighbour's normal n there: ``r = n · (x − q)``, Huber-weighted (``tasks.track``'s);
- **step**: a left twist δ of F about its pivot p moves x by ``ω × (x − p) + v``, so the
  Jacobian is ``[(x − p) × n, n]`` (yaw about the up axis and a translation for
  ``model.robot_frame=gravity-aligned``); the damped normal equations of every neighbour
  summed give δ, within a trust region of ``MAX_STEP``.

What the robot learns from a neighbour's map where that neighbour never was is its own
geometry again (consensus pulled it into the neighbour's weights): those points agree with
the robot's frame wherever it stands and only slow the step; the walls both mapped move it.
Robot 0 never registers (its frame is the team's gauge), so the team cannot drift as a whole.

The neighbours' weights are the decoded messages C-ADMM used this round (a message the defence
refused is not registered against); nothing new crosses the wire. F then moves by these steps
alone, not by Adam with the field (``PoseRefiner``'s ``registered``): the field's own
loss cannot see the offset, and it pulled F the way the map was.
"""

from __future__ import annotations

import copy
import dataclasses
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor, nn

from ddnerf.algorithms.flat import FlatParameters
from ddnerf.data.stream import FrameStream, RGBDBatcher
from ddnerf.eval.trajectory import ate
from ddnerf.models.poses import RobotFrame, se3_exp, se3_log, so3_exp
from ddnerf.tasks.refine import PoseRefiner
from ddnerf.tasks.track import damped_steps, huber_weights, normal_equations, point_jacobians

REGISTER_FRAMES = 8
"""Frames held whose pixels are registered in a round, drawn at random."""

REGISTER_RAYS = 128
"""Measured pixels per frame registered in a round."""

WINDOW = 0.3
"""Metres searched along a ray either side of the measured depth for the neighbour's surface:
the basin's scale (a frame off by 10 cm and 3° moves a wall 2.5 m away by up to 23 cm)."""

SEARCH_STEP = 0.01
"""Metres between the search's samples (the crossing itself is interpolated linearly)."""

ITERATIONS = 3
"""Gauss–Newton steps of the frame per round heard, each with a fresh association."""

MIN_POINTS = 64
"""A round with fewer associated points (over every neighbour) takes no step."""

MAX_STEP = (math.radians(1.0), 0.03)
"""The largest step of a frame per iteration: radians, metres (a trust region)."""


def surface_crossings(
    distance: Callable[[Tensor], Tensor],
    origins: Tensor,
    dirs: Tensor,
    depth: Tensor,
    window: float = WINDOW,
    step: float = SEARCH_STEP,
) -> tuple[Tensor, Tensor]:
    """Where each ray [M] meets a map's surface near its measured depth.

    Samples ``distance`` (the map's signed distance, positive in free space) at depths
    ``D − window … D + window`` along each ray and returns the depth [M] of the crossing from
    free space into the surface (a sign change from + to −, interpolated linearly) nearest to
    D, and whether one was found [M] (bool; the depth is D where not).
    """
    offsets = torch.arange(-window, window + step / 2, step, dtype=depth.dtype)
    t = (depth[:, None] + offsets[None, :]).clamp_min(1e-3)  # [M, S]
    points = origins[:, None, :] + t[..., None] * dirs[:, None, :]
    with torch.no_grad():
        s = distance(points.reshape(-1, 3)).reshape(t.shape)
    enter = (s[:, :-1] > 0) & (s[:, 1:] <= 0)  # [M, S - 1]
    frac = s[:, :-1] / (s[:, :-1] - s[:, 1:]).clamp_min(1e-12)
    cross = t[:, :-1] + frac.clamp(0, 1) * (t[:, 1:] - t[:, :-1])
    gap = torch.where(enter, (cross - depth[:, None]).abs(), torch.full_like(cross, math.inf))
    nearest = gap.argmin(-1)
    found = enter.any(-1)
    hit = cross.gather(1, nearest[:, None])[:, 0]
    return torch.where(found, hit, depth), found


def frame_jacobians(y: Tensor, normals: Tensor, kind: str, up: Tensor) -> Tensor:
    """The derivative [M, P] of point-to-plane residuals ``n · x`` with respect to a left step
    of a robot's frame about its pivot (y = x − pivot [M, 3], n [M, 3]): P = 6 for ``se3``
    (ω, v), 4 for ``gravity-aligned`` (yaw about ``up``, then v)."""
    jac = point_jacobians(y, normals)
    if kind == "se3":
        return jac
    return torch.cat([jac[:, :3] @ up.to(jac.dtype)[:, None], jac[:, 3:]], -1)


def compose_step(frame: RobotFrame, delta: Tensor) -> None:
    """F ← step(δ) · F about F's pivot, in place on F's variables: for ``se3``,
    ``ξ ← log(exp(δ) exp(ξ))``; for ``gravity-aligned`` (yaw ψ, then t), ``ψ ← ψ + δψ`` and
    ``t ← R(δψ) t + δt``."""
    with torch.no_grad():
        xi = frame.xi.detach()
        d = delta.to(xi.dtype)
        if frame.kind == "se3":
            new = se3_log(se3_exp(d[None]) @ se3_exp(xi[None]))[0]
        else:
            turn = so3_exp(d[None, :1] * frame.up.to(d.dtype))[0]
            new = torch.cat([xi[:1] + d[:1], turn @ xi[1:] + d[1:]])
        frame.xi.copy_(new)


def registration_terms(
    distance: Callable[[Tensor], Tensor],
    origins: Tensor,
    dirs: Tensor,
    depth: Tensor,
    pivot: Tensor,
    kind: str,
    up: Tensor,
) -> tuple[Tensor, Tensor, Tensor]:
    """The normal equations ``(H [P, P], g [P])`` of a frame's step against one map, and the
    residuals [M'] of the rays [M] (origins, directions, measured depths) that met its surface.

    Each ray meets the map at q (``surface_crossings``); its measured point x = o + D d gives
    the point-to-plane residual ``r = n · (x − q)``, n the map's unit normal at q; Huber's
    weights; the Jacobian ``frame_jacobians(x − pivot, n)``.
    """
    size = 6 if kind == "se3" else 4
    t, found = surface_crossings(distance, origins, dirs, depth)
    if not bool(found.any()):
        return torch.zeros(size, size), torch.zeros(size), depth.new_zeros(0)
    o, d, t, measured = origins[found], dirs[found], t[found], depth[found]
    q = (o + t[:, None] * d).requires_grad_(True)
    with torch.enable_grad():
        (grad,) = torch.autograd.grad(distance(q).sum(), q)
    n = grad / grad.norm(dim=-1, keepdim=True).clamp_min(1e-9)
    x = o + measured[:, None] * d
    r = (n * (x - q.detach())).sum(-1)
    jac = frame_jacobians(x - pivot.to(x.dtype), n, kind, up)
    group = torch.zeros(len(r), dtype=torch.int64)
    h, g, _ = normal_equations(jac, r, huber_weights(r), group, 1)
    return h[0], g[0], r


def frame_step(h: Tensor, g: Tensor, points: int, kind: str) -> Tensor:
    """The damped Gauss–Newton step δ [P] of ``(H, g)`` within the trust region (``trust``);
    zero below ``MIN_POINTS`` points."""
    delta = damped_steps(h[None], g[None], torch.tensor([float(points)]), MIN_POINTS)[0]
    return trust(delta, kind)


def trust(delta: Tensor, kind: str) -> Tensor:
    """δ scaled as a whole into ``MAX_STEP`` (its rotation: |ω|, or |ψ|)."""
    rotation = delta[:3].norm() if kind == "se3" else delta[:1].abs().sum()
    shift = delta[-3:].norm()
    over = max(float(rotation) / MAX_STEP[0], float(shift) / MAX_STEP[1], 1.0)
    return delta / over


@dataclass
class RoundFit:
    """One round's registration: the points associated over every neighbour in its last
    iteration, their median |residual| (cm), the step the round took (how far it moved the
    trajectory's first camera centre, cm, and its rotation, degrees), and the
    frame's error after it (its trajectory's first pose against the truth, cm and degrees)
    where the truth is known (else None)."""

    round: int
    points: int
    residual_cm: float
    step_cm: float
    step_deg: float
    error_cm: float | None = None
    error_deg: float | None = None


class FrameRegistration:
    """A team robot's local variables with its frame registered against the neighbours' maps
    (module doc): ``zero_grad``/``step`` are the inner variables' (the refiner's Adam, or the
    tracker), ``heard`` takes the round's registration steps.

    Args:
        inner: the variables stepped with the field (``PoseRefiner`` or ``tasks.track.Tracker``).
        refiner: the agent's pose variables; its one learned frame is registered.
        model: the agent's model (its flat parameters are what the neighbours send); a copy of
            it holds a neighbour's weights.
        field: of ``model``, the SDF field (``distance`` in units of its truncation).
        batcher: the measured rays of the agent's training views.
        stream: which frames are held in each round.
        true_first: the true camera-to-world pose [4, 4] of the trajectory's first frame, when
            known (the generated scenes): each round's frame error is recorded against it.
    """

    def __init__(
        self,
        inner,
        refiner: PoseRefiner,
        model: nn.Module,
        field: nn.Module,
        batcher: RGBDBatcher,
        stream: FrameStream,
        true_first: np.ndarray | None = None,
    ) -> None:
        learned = [i for i, f in enumerate(refiner.frames) if not f.fixed]
        if len(learned) != 1:
            raise ValueError(f"a robot registers one frame; this agent learns {len(learned)}")
        self.inner, self.refiner, self.stream, self.batcher = inner, refiner, stream, batcher
        self.segment = learned[0]
        self.frame = refiner.frames[self.segment]
        # the neighbour's map: a copy of this agent's model whose flat parameters are loaded
        self.scratch = copy.deepcopy(model)
        self.scratch_flat = FlatParameters(self.scratch)
        self.scratch_field = _same_module(model, field, self.scratch)
        self.truncation = float(field.truncation)
        self.true_first = true_first
        self.fits: list[RoundFit] = []

    def zero_grad(self) -> None:
        if self.inner is not None:
            self.inner.zero_grad()

    def step(self) -> None:
        if self.inner is not None:
            self.inner.step()

    def frames(self) -> np.ndarray:
        """This round's frames: up to ``REGISTER_FRAMES`` of those held with measured depth,
        drawn at random."""
        _, keys = self.stream.current
        keys = keys[self.batcher.counts[keys].numpy() > 0]
        pick = torch.randperm(len(keys), generator=self.batcher.generator)[:REGISTER_FRAMES]
        return np.unique(keys[pick.numpy()])

    def heard(self, k: int, fields: Mapping[int, Tensor]) -> None:
        """Round k's registration steps of the frame against the neighbours' weights ``fields``
        ({rank: flat parameters [P]}, the messages used this round); none in round 0, where
        every agent is still at the team's Θ⁰."""
        if k == 0 or not fields:
            return
        frames = self.frames()
        if not len(frames):
            return
        batch = self.batcher.per_frame(frames, REGISTER_RAYS)
        before = self.frame.transform().detach().clone()
        points = residual = 0.0
        for _ in range(ITERATIONS):
            h, g, points, residual = self._normal_equations(batch, fields)
            if points < MIN_POINTS:
                break
            compose_step(self.frame, frame_step(h, g, points, self.frame.kind))
        moved = self.frame.transform().detach() @ torch.linalg.inv(before)
        angle = math.degrees(float(se3_log(moved[None])[0, :3].norm()))
        start = before[:3, :3] @ self.frame.pivot + before[:3, 3]  # the first camera centre
        shift = float((moved[:3, :3] @ start + moved[:3, 3] - start).norm())
        fit = RoundFit(k, int(points), 100 * residual, 100 * shift, angle)
        if self.true_first is not None:
            a = self.refiner.segments[self.segment][0]
            first = self.refiner.refined()[[a]]
            error = ate(first, self.true_first[None])
            fit.error_cm, fit.error_deg = error["translation_cm"], error["rotation_deg"]
        self.fits.append(fit)

    def _normal_equations(self, batch, fields: Mapping[int, Tensor]):
        """``(H, g, points, median |r|)`` of the frame's step over every neighbour's map, the
        rays at the current poses."""
        with torch.no_grad():
            origins, dirs = self.refiner.move(batch.origins, batch.dirs, batch.frame)
        frame = self.frame
        size = 6 if frame.kind == "se3" else 4
        h, g, residuals = torch.zeros(size, size), torch.zeros(size), []
        for theta in fields.values():
            with torch.no_grad():
                self.scratch_flat.data.copy_(theta)
            hj, gj, r = registration_terms(
                self.scratch_field.distance, origins, dirs, batch.depth, frame.pivot,
                frame.kind, frame.up,
            )
            h, g = h + hj, g + gj
            residuals.append(r.abs())
        r = torch.cat(residuals)
        return h, g, len(r), float(r.median()) if len(r) else math.nan

    def outputs(self) -> dict:
        """results.json's ``registration`` of this agent: ``rounds``, one ``RoundFit`` (as a
        dict) per round registered."""
        return {"rounds": [dataclasses.asdict(f) for f in self.fits]}


def _same_module(model: nn.Module, part: nn.Module, copy_of_model: nn.Module) -> nn.Module:
    """The submodule of ``copy_of_model`` at ``part``'s place in ``model``."""
    for name, module in model.named_modules():
        if module is part:
            return copy_of_model.get_submodule(name) if name else copy_of_model
    raise ValueError("the field is not a submodule of the model")

