"""Gauss–Newton tracking (tasks/track.py): the Jacobian against finite differences, the damped
steps, and drift tracked away against an exact map of the toy room, where exact poses stay."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from ddnerf.data.pose_noise import axis_angle, rigid
from ddnerf.data.stream import FrameStream, RGBDBatcher
from ddnerf.data.views import Views
from ddnerf.eval.trajectory import position_errors, rotation_errors
from ddnerf.models.poses import se3_exp
from ddnerf.tasks.refine import PoseRefiner
from ddnerf.tasks.track import Tracker, damped_steps, normal_equations, point_jacobians
from tests.unit.test_refine import looking_around, measured_points, room_sdf

TRUNCATION = 0.1


class RoomMap:
    """The toy room's exact signed distance, as ``SDFField`` gives it (units of τ)."""

    truncation = TRUNCATION

    def distance(self, points: torch.Tensor) -> torch.Tensor:
        return room_sdf(points.double()).to(points.dtype) / TRUNCATION


def room_views(true: np.ndarray, given: np.ndarray, size: int = 16, focal: float = 0.4) -> Views:
    """Depth views of the room measured at the ``true`` poses, believed at ``given``: a wide
    lens (102° at 0.4), which sees a corner from every pose, so every pose is determined."""
    rays = measured_points(true, size, focal)
    depths = np.stack([t.reshape(size, size).numpy() for _, _, t in rays])
    images = np.full((len(true), size, size, 3), 0.5, dtype=np.float32)
    names = [f"f{k}" for k in range(len(true))]
    return Views(images, given.astype(np.float32), focal * size, size, size, 0.05, 6.0, names,
                 depths=depths.astype(np.float32), true_poses=true.astype(np.float32))


def track(true: np.ndarray, given: np.ndarray, steps: int, prior: float = 0.0) -> np.ndarray:
    """The refined poses after ``steps`` tracking steps of frames given at ``given``."""
    views = room_views(true, given)
    refiner = PoseRefiner(given, [(0, len(given))], steps, None, "first", [False], prior=prior)
    stream = FrameStream([(0, len(given))], False, 5, 1)
    batcher = RGBDBatcher(views, 1, torch.Generator().manual_seed(0))
    tracker = Tracker(refiner, RoomMap(), batcher, stream)
    for _ in range(steps):
        tracker.step()
    return refiner.refined()


def test_the_point_jacobian_is_the_residuals_derivative():
    gen = torch.Generator().manual_seed(1)
    y, m = (torch.randn(5, 3, generator=gen, dtype=torch.float64) for _ in range(2))
    jac = point_jacobians(y, m)
    for i in range(6):  # the residual m · (exp(ε e_i) y − y) / ε
        e = torch.zeros(1, 6, dtype=torch.float64)
        e[0, i] = 1e-6
        moved = y @ se3_exp(e)[0, :3, :3].T + se3_exp(e)[0, :3, 3]
        numeric = ((moved - y) * m).sum(-1) / 1e-6
        torch.testing.assert_close(jac[:, i], numeric, atol=1e-5, rtol=1e-5)


def test_damped_steps_solve_the_normal_equations_and_skip_thin_groups():
    gen = torch.Generator().manual_seed(2)
    jac = torch.randn(40, 6, generator=gen, dtype=torch.float64)
    truth = torch.tensor([0.01, -0.02, 0.005, 0.03, 0.0, -0.01], dtype=torch.float64)
    residual = -(jac @ truth)  # a step of `truth` cancels them
    group = torch.cat([torch.zeros(30), torch.ones(10)]).long()
    h, g, count = normal_equations(jac, residual, torch.ones(40, dtype=torch.float64), group, 2)
    step = damped_steps(h, g, count, min_points=16)
    assert float((step[0] - truth).norm()) < 0.02 * float(truth.norm())  # λ shrinks it ~1 %
    assert torch.equal(step[1], torch.zeros(6, dtype=torch.float64))


@pytest.mark.parametrize("prior", [0.0, 100.0])
def test_drift_is_tracked_away_and_exact_poses_stay(prior):
    true = looking_around(8)
    rng = np.random.default_rng(3)
    given = true.copy()
    for k in range(1, 8):  # each frame off by up to 4 cm and 1.5°, the first exact (the gauge)
        axis = rng.normal(size=3)
        given[k] = rigid(axis_angle(axis / np.linalg.norm(axis), math.radians(1.5)),
                         rng.uniform(-0.025, 0.025, 3)) @ true[k]
    refined = track(true, given, steps=40, prior=prior)
    assert 100 * position_errors(given, true).max() > 2
    # the prior holds each step to its given (here wrong) relative motion: within a millimetre
    assert 100 * position_errors(refined, true).max() < (0.1 if prior else 0.05)
    assert rotation_errors(refined, true).max() < 0.05
    exact = track(true, true, steps=40, prior=prior)
    assert 100 * position_errors(exact, true).max() < 1e-3
