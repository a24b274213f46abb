"""Each agent's own pose refinement (``model.refine_poses``): a correction per training frame
and, for robots, one transform placing the robot's frame in the team's, learned jointly with
the field in the primal steps.

# Shapes: N frames of the agent, B rays of a batch, S trajectories the agent holds.

The corrected camera-to-world pose of frame k, of trajectory s, is

    T'_k = F_s · P_k exp(ξ_k) P_k⁻¹ · T_k

with T_k the given pose, ξ_k its correction turning about its own camera centre (P_k,
``models.poses.FrameCorrections``) and F_s the trajectory's frame (``models.poses.RobotFrame``,
from ``model.frame_start`` or the identity). A ray of frame k is moved by ``G_k = T'_k T_k⁻¹``:
``o' = R_G o + t_G``, ``d' = R_G d``; so the loss's gradient reaches ξ and F through the points
the field sees. The pose variables are the agent's alone: they are not parameters of the field,
so C-ADMM's consensus, the messages, their codecs and bytes are those of the field only.

The gauge. A field and every pose moved by one rigid motion render the same images, so the team
needs something that holds still:

- robots (``mapping``): each trajectory's first correction is fixed (``anchor="first"``: an
  odometry starts where the robot is, in its own frame), so F_s carries the trajectory's place;
  the frame of trajectory 0 (robot 0, or the server's first trajectory) is fixed at its start:
  robot 0's frame is the team's;
- photos (``radiance``): the corrections are held to zero mean (``anchor="mean"``): the given
  poses are right on average.

The odometry prior (``model.pose_prior``, mapping) ties consecutive frames of a trajectory to
their given relative motion, so that a trajectory bends only where the data asks.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn

from ddnerf.algorithms import Role
from ddnerf.data.views import Views
from ddnerf.eval.trajectory import ate, trajectory_errors
from ddnerf.io import write_atomic
from ddnerf.models.poses import (
    FrameCorrections,
    RobotFrame,
    about,
    coarse_to_fine_weights,
    rigid_inverse,
    se3_exp,
    se3_log,
)
from ddnerf.models.poses import odometry_prior as prior_term

LR_DECAY = 0.1
"""Adam's pose step size falls log-linearly to this fraction of ``model.pose_lr`` over the run."""


class PoseRefiner(nn.Module):
    """One agent's pose variables, their prior and their optimiser.

    Args:
        given: the given camera-to-world poses [N, 4, 4] of the agent's frames.
        segments: [start, end) frame ranges of its trajectories (one per trajectory).
        total_steps: primal steps of the whole run (the step-size schedule's length).
        lr: Adam's step size at the start; None: no optimiser (``tasks.track`` steps the
            variables itself).
        anchor: the corrections' gauge (``FrameCorrections``): "first" or "mean".
        learn_frames: per trajectory, whether its frame F_s is learned (else fixed at its start).
        frame_kind: ``RobotFrame``'s kind.
        starts: per trajectory, F_s's starting guess [4, 4] (None: the identity).
        prior: the odometry prior's weight per metre (0: none).
        registered: the learned frames move by ``tasks.register``'s steps against the
            neighbours' maps, not by Adam (which steps the corrections alone then).
    """

    def __init__(
        self,
        given: np.ndarray,
        segments: Sequence[tuple[int, int]],
        total_steps: int,
        lr: float | None,
        anchor: str,
        learn_frames: Sequence[bool],
        frame_kind: str = "se3",
        starts: Sequence[np.ndarray | None] | None = None,
        prior: float = 0.0,
        registered: bool = False,
    ) -> None:
        super().__init__()
        given_t = torch.from_numpy(np.ascontiguousarray(given, dtype=np.float32))
        n, centres = len(given_t), given_t[:, :3, 3]
        if len(learn_frames) != len(segments):
            raise ValueError(f"{len(learn_frames)} frame settings for {len(segments)} trajectories")
        starts = list(starts) if starts is not None else [None] * len(segments)
        self.register_buffer("given", given_t)
        firsts = [a for a, _ in segments]
        self.corrections = FrameCorrections(n, pivots=centres, anchor=anchor, firsts=firsts)
        self.frames = nn.ModuleList(
            RobotFrame(start, frame_kind, fixed=not learn, pivot=centres[a])
            for (a, _), learn, start in zip(segments, learn_frames, starts)
        )
        owner = torch.zeros(n, dtype=torch.int64)
        for s, (a, b) in enumerate(segments):
            owner[a:b] = s
        self.register_buffer("owner", owner)
        self.segments = [(int(a), int(b)) for a, b in segments]
        self.prior_weight = float(prior)
        self.lr, self.total_steps, self.steps = lr, max(int(total_steps), 1), 0
        self.registered = bool(registered)
        stepped = self.corrections.parameters() if registered else self.parameters()
        self.optimizer = None if lr is None else torch.optim.Adam(list(stepped), lr=lr)

    @property
    def progress(self) -> float:
        """The fraction of the run's primal steps taken, in [0, 1]."""
        return min(self.steps / self.total_steps, 1.0)

    def motions(self) -> Tensor:
        """``G_k = F_s P_k exp(ξ_k) P_k⁻¹`` [N, 4, 4] of every frame: what moves a given pose
        (and its rays) to the corrected one. A step computes them once and passes them to
        ``move`` and ``prior`` (N small transforms: cheaper than one per ray)."""
        frames = torch.stack([f.transform() for f in self.frames])
        index = torch.arange(len(self.given), device=self.given.device)
        return frames[self.owner] @ self.corrections.transforms(index)

    def move(
        self, origins: Tensor, dirs: Tensor, index: Tensor, motions: Tensor | None = None
    ) -> tuple[Tensor, Tensor]:
        """Rays [B, 3] of the frames ``index`` [B], moved from the given poses to the
        corrected ones (by ``motions``, default: this step's)."""
        g = (self.motions() if motions is None else motions)[index].to(origins.dtype)
        r, t = g[:, :3, :3], g[:, :3, 3]
        moved = (r @ origins[:, :, None])[:, :, 0] + t
        return moved, (r @ dirs[:, :, None])[:, :, 0]

    def poses(self, motions: Tensor | None = None) -> Tensor:
        """Every frame's corrected pose T'_k [N, 4, 4] (differentiable)."""
        return (self.motions() if motions is None else motions) @ self.given

    def prior(self, motions: Tensor | None = None) -> Tensor:
        """The odometry prior over every trajectory (a scalar; 0 without one)."""
        if not self.prior_weight or not any(p.requires_grad for p in self.parameters()):
            return self.given.new_zeros(())
        corrected = self.poses(motions)
        terms = [
            prior_term(corrected[a:b], self.given[a:b], self.prior_weight)
            for a, b in self.segments
        ]
        return torch.stack(terms).sum()

    def arrive(self, ends: Sequence[int]) -> None:
        """Frames not held yet take their trajectory's newest correction: per trajectory, every
        frame from ``ends[s]`` (its frames [a, ends[s]) are held) moves by the same rigid motion
        ``P_k exp(ξ_k) P_k⁻¹`` as frame ``ends[s] − 1``. An odometry's error grows along its
        path, so a frame arriving next starts where the last one held was corrected to, not at
        the given pose (which the newest frames, most drawn from, would print into the map)."""
        c = self.corrections
        if c.fixed:
            return
        with torch.no_grad():
            for (a, b), end in zip(self.segments, ends):
                if end >= b or end <= a:
                    continue
                last = about(se3_exp(c.twists()[end - 1 : end]), c.pivots[end - 1 : end])
                # P_j⁻¹ G P_j for every frame j not yet held: the same rigid motion about its pivot
                shift = torch.eye(4, dtype=last.dtype).repeat(b - end, 1, 1)
                shift[:, :3, 3] = c.pivots[end:b]
                c.xi[end:b] = se3_log(rigid_inverse(shift) @ last @ shift).to(c.xi.dtype)

    def window(self, levels: int, span: Sequence[float] | None) -> Tensor | None:
        """BARF's weights [levels] of an encoding's levels at this progress over ``span``
        ([start, end] of the run), or None (every level) without one."""
        if span is None:
            return None
        return coarse_to_fine_weights(self.progress, levels, float(span[0]), float(span[1]))

    def zero_grad(self, set_to_none: bool = True) -> None:
        self.optimizer.zero_grad(set_to_none=set_to_none)

    def step(self) -> None:
        """One Adam step of the pose variables (after the field's), step size decayed."""
        lr = self.lr * LR_DECAY**self.progress
        for group in self.optimizer.param_groups:
            group["lr"] = lr
        self.optimizer.step()
        self.steps += 1

    def refined(self) -> np.ndarray:
        """Every frame's corrected pose, float64 [N, 4, 4]."""
        with torch.no_grad():
            return self.poses().double().cpu().numpy()

    def state(self) -> dict[str, Any]:
        """What a checkpoint keeps to continue exactly: the variables, Adam's state, steps."""
        return {
            "variables": {k: v.detach().clone() for k, v in self.state_dict().items()},
            "optimizer": None if self.optimizer is None else self.optimizer.state_dict(),
            "steps": self.steps,
        }

    def load_state(self, state: dict[str, Any]) -> None:
        self.load_state_dict(state["variables"])
        if self.optimizer is not None:
            self.optimizer.load_state_dict(state["optimizer"])
        self.steps = int(state["steps"])


def frame_start(guess: Sequence[float] | None) -> np.ndarray | None:
    """F₀ [4, 4] of ``model.frame_start``'s [x, y, z, yaw_deg] (yaw about z), or None."""
    if guess is None:
        return None
    x, y, z, yaw = (float(v) for v in guess)
    c, s = np.cos(np.radians(yaw)), np.sin(np.radians(yaw))
    out = np.eye(4)
    out[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
    out[:3, 3] = (x, y, z)
    return out


def robot_refiner(
    cfg: Any,
    views: Views,
    segments: Sequence[tuple[int, int]],
    held: Sequence[int],
    trajectories: int,
    rounds: int,
) -> PoseRefiner:
    """The refiner of an agent holding the trajectories ``held`` (of ``trajectories``) as
    ``segments`` of its ``views``: each trajectory's first correction fixed, its frame learned
    with ``refine_poses=frames+frame`` unless it is trajectory 0 (the team's frame) or the
    agent trains alone (nobody to place it against): a team robot's by registration against
    its neighbours' maps (``tasks.register``), the server's by Adam with its field. Raises
    ValueError (one line) when ``model.frame_start`` does not give one guess per trajectory."""
    m = cfg.model
    guesses = m.frame_start
    if guesses is not None and len(guesses) != trajectories:
        raise ValueError(
            f"model.frame_start has {len(guesses)} guesses for {trajectories} robots' "
            "trajectories: give one [x, y, z, yaw_deg] per robot (robot 0's is the team's frame)"
        )
    alone = cfg.role is Role.ALONE
    learn = [m.refine_poses == "frames+frame" and t != 0 and not alone for t in held]
    starts = [None if guesses is None or t == 0 else frame_start(guesses[t]) for t in held]
    lr = m.pose_lr if m.pose_solver == "joint" else None  # else tasks.track steps them
    return PoseRefiner(
        views.poses, segments, rounds * cfg.algorithm.primal_steps, lr, "first", learn,
        m.robot_frame, starts, m.pose_prior, registered=cfg.role is Role.TEAM and any(learn),
    )


def photo_refiner(cfg: Any, views: Views, rounds: int) -> PoseRefiner:
    """The refiner of an agent's photos: a correction per view, held to zero mean."""
    steps = rounds * cfg.algorithm.primal_steps
    return PoseRefiner(views.poses, [(0, len(views))], steps, cfg.model.pose_lr, "mean", [False])


def true_posed(views: Views) -> Views:
    """``views`` at their true poses when those are known (``Views.true_poses``), else as
    given: what the evaluation, which knows the truth, judges a map from."""
    if views.true_poses is None:
        return views
    return dataclasses.replace(views, poses=views.true_poses, true_poses=None)


def pose_outputs(
    refiner: PoseRefiner, views: Views, run_dir: Path, rank: int, recorder: Any, k: int
) -> dict[str, Any]:
    """An agent's results.json keys of its refined poses, ``poses/agent_<rank>.npz`` (given,
    refined and, when known, true poses) and the three trajectories in the recorder.

    Keys: ``ate_refined`` (``eval.trajectory.trajectory_errors`` of the refined poses) and,
    when a robot's frame was learned, ``frame_error``: per trajectory held, the error of its
    first pose (which only the frame moves) as given and as refined; both only when the true
    poses are known.
    """
    refined = refiner.refined()
    out_dir = run_dir / "poses"
    arrays = {"given": views.poses.astype(np.float64), "refined": refined}
    if views.true_poses is not None:
        arrays["true"] = views.true_poses.astype(np.float64)
    write_atomic(out_dir / f"agent_{rank}.npz", lambda f: np.savez(f, **arrays))
    for name, poses in arrays.items():
        recorder.geometry(k, rank, f"trajectory_{name}", poses[:, :3, 3])
    if views.true_poses is None:
        return {}
    out: dict[str, Any] = {"ate_refined": trajectory_errors(refined, arrays["true"])}
    if any(not f.fixed for f in refiner.frames):
        firsts = [a for a, _ in refiner.segments]
        true = arrays["true"][firsts]
        out["frame_error"] = [
            {"given": ate(arrays["given"][[a]], true[[i]]), "refined": ate(refined[[a]], true[[i]])}
            for i, a in enumerate(firsts)
        ]
    return out


def pose_lines(results: dict[str, Any]) -> list[str]:
    """The printed table of given and refined trajectory errors (raw, in the team's frame), one
    row per agent; nothing when no agent's poses were refined against known truth."""
    rows = [a for a in results["per_agent"] if "ate_refined" in a]
    if not rows:
        return []
    head = f"{'agent':>5}  {'given cm':>9}  {'given °':>8}  {'refined cm':>10}  {'refined °':>9}"
    head += f"  {'frame cm':>15}  {'frame °':>13}"
    lines = ["poses (absolute trajectory error, RMSE in the team's frame)", head, "-" * len(head)]
    for a in rows:
        g, r = a["ate_given"]["raw"], a["ate_refined"]["raw"]
        line = f"{a['rank']:>5}  {g['translation_cm']:>9.2f}  {g['rotation_deg']:>8.3f}  "
        line += f"{r['translation_cm']:>10.2f}  {r['rotation_deg']:>9.3f}"
        for f in a.get("frame_error", []):
            fg, fr = f["given"], f["refined"]
            line += f"  {fg['translation_cm']:>6.2f} → {fr['translation_cm']:>5.2f}"
            line += f"  {fg['rotation_deg']:>5.2f} → {fr['rotation_deg']:>5.3f}"
        lines.append(line)
    return lines
